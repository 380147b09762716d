"""``python -m tiebreak.cli ...``: the same as the ``tiebreak`` command."""

from tiebreak.cli.commands import main

if __name__ == "__main__":
    main()
