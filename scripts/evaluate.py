"""``mjxcath-eval`` from a checkout (``python scripts/evaluate.py --help``): the logic is ``mjxcath.cli.evaluate``."""

from mjxcath.cli.evaluate import main

if __name__ == "__main__":
    raise SystemExit(main())
