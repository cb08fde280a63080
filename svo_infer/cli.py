"""Command-line interface (placeholder, filled in below)."""


def main(argv=None):
    raise SystemExit("svo-infer: not yet implemented")
