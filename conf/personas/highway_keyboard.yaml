# The scripted drivers plus the person recorded with `tiebreak record-keyboard env=highway`.
defaults:
  - highway
human:
  env: highway
  description: "a person at the keyboard"
  recorded: ${artifacts.root}/keyboard/human
