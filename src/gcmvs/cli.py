"""What the ``argparse`` command lines share: help that shows every option's default, and descriptions taken
from module docstrings without their reST markup."""

from __future__ import annotations

import argparse
import re

__all__ = ["HelpFormatter", "plain"]

_ROLE = re.compile(r":\w+:`(~?)([^`]+)`")  # :func:`~a.b.name` -> name, :mod:`a.b` -> a.b, as Sphinx


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Appends ``(default: X)`` to each option's help unless the help says ``(default...`` itself, as an
    option whose default is None (computed at run time) does. A description keeps its paragraphs; one that
    starts indented (a list) is kept as it is."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        fill = super()._fill_text
        return "\n\n".join(
            indent + p.replace("\n", "\n" + indent) if p.startswith(" ") else fill(p, width, indent)
            for p in text.split("\n\n")
        )

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None or "(default" in (action.help or ""):
            return action.help or ""
        return super()._get_help_string(action)


def plain(text: str) -> str:
    """``text`` (reST from a docstring) as terminal text: ``code`` and :role:`target` lose their markup."""
    return _ROLE.sub(lambda m: m[2].rsplit(".", 1)[-1] if m[1] else m[2], text).replace("``", "")
