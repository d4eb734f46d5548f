"""``mjxcath-export`` from a checkout (``python scripts/export_policy.py --help``): the logic is ``mjxcath.cli.export``."""

from mjxcath.cli.export import main

if __name__ == "__main__":
    raise SystemExit(main())
