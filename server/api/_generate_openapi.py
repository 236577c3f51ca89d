"""Write ``web_assets/openapi.json``: the HTTP parts composed with planner_core's contract.

    python -m server.api._generate_openapi          # write it
    python -m server.api._generate_openapi --check  # exit 1 if it is stale
"""

from __future__ import annotations

import argparse
import sys

from ._schema import GENERATED, generated_document, render


def main(argv: list[str] | None = None) -> int:
    """Write (or with ``--check``, compare) ``web_assets/openapi.json``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only compare; exit 1 if the file is stale")
    args = ap.parse_args(argv)
    text = render(generated_document())
    if args.check:
        current = GENERATED.read_text(encoding="utf-8") if GENERATED.exists() else ""
        if current != text:
            print(f"{GENERATED} is stale: run python -m server.api._generate_openapi", file=sys.stderr)
            return 1
        return 0
    GENERATED.write_text(text, encoding="utf-8")
    print(f"wrote {GENERATED}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
