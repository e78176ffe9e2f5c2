"""Each subcommand is a plain function of keyword arguments named after its options (navjax.cli.parse):
no function takes an argparse Namespace, and the parser and the functions agree on every option's
name and default, so a script that calls ``cmd_run(drive=..., config="gnss_ins")`` gets what
``navjax run DRIVE --config gnss_ins`` does."""

import argparse
import functools
import inspect
import sys
from pathlib import Path

import pytest

from navjax import cli


def _leaves(parser, path=()):
    """(command path, leaf parser) of every subcommand (``convert kingston`` is a leaf)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for a in subs:
        for name, q in a.choices.items():
            yield from _leaves(q, path + (name,))


LEAVES = list(_leaves(cli.build_parser()))


def accepted(func) -> dict:
    """The keyword arguments ``func`` takes: name -> default (inspect.Parameter.empty: required).
    A ``**options`` function takes its module's ``Options`` fields; ``convert``'s takes its
    format's converter's."""
    fmt = None
    if isinstance(func, functools.partial):
        fmt, func = func.args[0], func.func
    out = {}
    for p in inspect.signature(func).parameters.values():
        if p.kind is p.KEYWORD_ONLY:
            out[p.name] = p.default
        elif p.kind is p.VAR_KEYWORD:
            module = sys.modules[func.__module__]
            if hasattr(module, "Options"):
                out.update({f: module.Options._field_defaults.get(f, inspect.Parameter.empty)
                            for f in module.Options._fields})
            else:
                conv = module.CONVERTERS[fmt]
                out.update({q.name: q.default for q in inspect.signature(conv).parameters.values()
                            if q.kind is q.KEYWORD_ONLY})
    return out


def test_every_subcommand_is_found():
    names = {" ".join(p) for p, _ in LEAVES}
    assert {"simulate", "run", "smooth", "fit", "montecarlo", "budget", "bench", "demo", "convert kingston",
            "convert rosbag"} <= names, names


@pytest.mark.parametrize("path,parser", LEAVES, ids=[" ".join(p) for p, _ in LEAVES])
def test_the_function_takes_the_options_with_their_defaults(path, parser):
    func = parser.get_default("func")
    takes = accepted(func)
    target = func.func if isinstance(func, functools.partial) else func
    assert not [p for p in inspect.signature(target).parameters.values()
                if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.name != "fmt"], \
        "options are keyword-only"
    dests = {a.dest: a for a in parser._actions if a.dest not in ("help",) + cli._NOT_OPTIONS}
    assert set(dests) == set(takes), (sorted(set(dests) ^ set(takes)))
    for name, a in dests.items():
        if a.required or not a.option_strings:  # a positional or a required option: no default
            assert takes[name] is inspect.Parameter.empty, (name, takes[name])
        else:
            assert takes[name] == a.default, (name, takes[name], a.default)


def test_the_parse_gives_the_function_and_its_keywords(tmp_path):
    """``navjax run D --config gnss_ins --verbose``: the parsed keywords bind to cmd_run, the way a
    script calls it."""
    from navjax.commands.run import cmd_run

    cmd = cli.parse(["run", str(tmp_path), "--config", "gnss_ins", "--outage", "+1:2", "--verbose"])
    assert cmd.func is cmd_run and cmd.command == "run" and cmd.verbose
    bound = inspect.signature(cmd_run).bind(**cmd.options)
    assert bound.arguments["drive"] == Path(tmp_path) and cmd.options["config"] == "gnss_ins"
    assert cmd.options["outage"] == ["+1:2"] and "func" not in cmd.options and "verbose" not in cmd.options


def test_a_mismatch_is_caught():
    """The check sees a default that differs and an option the function does not take."""
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=200)

    def f(*, steps=100):
        return steps

    p.set_defaults(func=f)
    with pytest.raises(AssertionError, match="steps"):
        test_the_function_takes_the_options_with_their_defaults(("x",), p)
    p.add_argument("--extra")
    with pytest.raises(AssertionError, match="extra"):
        test_the_function_takes_the_options_with_their_defaults(("x",), p)
