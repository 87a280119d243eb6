"""Every option of the argparse command lines has help text that shows its default, and their help prints no
reST markup."""

from __future__ import annotations

import argparse

import pytest

from gcmvs.cli import plain
from gcmvs.data.synthetic.__main__ import _parser as synthetic_parser
from gcmvs.demo import _parser as demo_parser
from gcmvs.evaluate import _parser as evaluate_parser
from gcmvs.experiments.__main__ import _parser as experiments_parser
from gcmvs.experiments.studies import _parser as studies_parser
from gcmvs.experiments.tables import load_tables
from gcmvs.fusion.__main__ import _parser as fusion_parser
from gcmvs.models.reference import _parser as reference_parser

PARSERS = {
    "gcmvs.fusion": fusion_parser,
    "gcmvs.evaluate": evaluate_parser,
    "gcmvs.experiments": lambda: experiments_parser(load_tables()),
    "gcmvs.data.synthetic": synthetic_parser,
    "gcmvs.models.reference": reference_parser,
    "gcmvs.experiments.studies": studies_parser,
    "gcmvs.demo": demo_parser,
}


def _parsers(parser: argparse.ArgumentParser):
    """``parser`` and its subcommands' parsers."""
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                yield from _parsers(child)


def _shown(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


@pytest.mark.parametrize("command", PARSERS)
def test_every_option_has_help_showing_its_default(command):
    options = 0
    for parser in _parsers(PARSERS[command]()):
        text = parser.format_help()
        assert "`" not in text and ":func:" not in text, parser.prog  # reST markup left in
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction | argparse._SubParsersAction):
                continue
            options += 1
            where = f"{parser.prog} {'/'.join(action.option_strings) or action.dest}"
            shown = parser._get_formatter()._expand_help(action) if action.help else ""
            assert shown.strip(), f"{where}: no help text"
            if action.required or not action.option_strings and action.nargs not in ("?", "*"):
                continue  # nothing to default to
            assert "(default" in shown, f"{where}: the help does not show the default: {shown!r}"
            if action.default is not None and not isinstance(action.default, bool | list | tuple):
                assert _shown(action.default) in shown, f"{where}: the help shows another default: {shown!r}"
    assert options >= 5


def test_fusion_help_names_the_method_defaults():
    text = " ".join(fusion_parser().format_help().split())
    for option in ("--method", "--dtype", "--prob-threshold", "--disp-threshold", "--num-consistent"):
        assert option in text
    assert "(default: normal)" in text and "(default: float32)" in text
    assert "(default: fusibile 0.09 with --dataset dtu, 0.25 with tnt; gipuma 0.09)" in text


def test_plain_drops_rest_markup_as_sphinx_shows_it():
    text = "``python -m x``: see :func:`~gcmvs.fusion.ply.ply_name` and :mod:`gcmvs.evaluation.dtu`."
    assert plain(text) == "python -m x: see ply_name and gcmvs.evaluation.dtu."
