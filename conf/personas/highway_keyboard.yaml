# The scripted drivers plus the person recorded with `tiebreak record-demos env=highway --keyboard`.
defaults:
  - highway
human:
  env: highway
  description: "a person at the keyboard"
  recorded: ${artifacts.root}/keyboard/human
