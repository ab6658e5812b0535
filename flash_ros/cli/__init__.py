"""Console scripts: thin argument parsing around the library; each refuses options it would ignore."""

from __future__ import annotations

import argparse


def given(args: argparse.Namespace, *options: str) -> str:
    """The options among `options` ('--predictions-topic', ...) that the command line set (value not None), joined
    with 'and' for an error message; '' if none. The options concerned default to None for this."""
    named = [o for o in options if getattr(args, o.lstrip('-').replace('-', '_')) is not None]
    return ' and '.join(named)
