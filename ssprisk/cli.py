"""The ``ssprisk`` command line."""

from __future__ import annotations

import argparse
import sys

from . import __version__

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no traceback
        self.exit(2, f"ssprisk: error: {message}\n")


def _demo(args) -> int:
    from .bellman import solve
    from .errors import IllPosedError
    from .examples import one_state_example
    from .risk import CVaR, EVaR, Expectation
    from .wellposed import proposition2_bound, robust_certificate

    ssp = one_state_example()
    print("One-state SSP: cost 1, self-loop 0.5, goal 0.5")
    print(f"Proposition 2 bound: {proposition2_bound(ssp).bound:g}")
    for risk in (Expectation(), CVaR(0.7), EVaR(0.7), CVaR(0.5)):
        cert = robust_certificate(ssp, risk)
        try:
            val = f"{solve(ssp, risk).value_at():.6g}"
        except IllPosedError:
            val = "inf"
        print(f"  {risk.name:<9} J*(s0) = {val:<10} robust bound = {cert.bound:g}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="ssprisk", description="Risk-averse stochastic shortest path planning.")
    p.add_argument("--version", action="version", version=f"ssprisk {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    d = sub.add_parser("demo", help="solve the one-state counterexample under E, CVaR and EVaR")
    d.set_defaults(func=_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ssprisk`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, RuntimeError) as exc:  # user-facing errors: one line, no traceback
        print(f"ssprisk: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
