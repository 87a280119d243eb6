"""What the ``argparse`` command lines share: help that shows every option's default, and descriptions taken
from module docstrings without their reST markup."""

from __future__ import annotations

import argparse
import re

__all__ = ["HelpFormatter", "plain"]

_ROLE = re.compile(r":\w+:`~?(?:[\w.]*\.)?([^`]+)`")  # :func:`~gcmvs.fusion.ply.ply_name` -> ply_name


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Appends ``(default: X)`` to each option's help; an option whose default is None (computed at run time)
    says what it is in its own help instead. A description keeps its paragraphs."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        fill = super()._fill_text
        return "\n\n".join(fill(paragraph, width, indent) for paragraph in text.split("\n\n"))

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None:
            return action.help or ""
        return super()._get_help_string(action)


def plain(text: str) -> str:
    """``text`` (reST from a docstring) as terminal text: ``code`` and :role:`target` lose their markup."""
    return _ROLE.sub(r"\1", text).replace("``", "")
