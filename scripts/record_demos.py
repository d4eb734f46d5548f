"""``python scripts/record_demos.py --help``: the logic is ``mjxcath.cli.demos``."""

from mjxcath.cli.demos import main

if __name__ == "__main__":
    raise SystemExit(main())
