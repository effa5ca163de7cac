"""CLI manners: a missing extra is one line naming it, progress lines when piped, one warning format."""

import io
import sys

import pytest

from vatools import cli, progress


def test_a_missing_extra_is_one_line_naming_it(monkeypatch, capsys):
    import vatools.cli.ls as ls

    def needs_matplotlib(args):
        raise ModuleNotFoundError("No module named 'matplotlib'", name="matplotlib")
    monkeypatch.setattr(ls, "run", needs_matplotlib)
    assert cli.main(["ls"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ['vatools ls: error: this needs matplotlib, which is not installed: pip install "vatools[plot]"']


def test_an_unknown_missing_module_is_a_bug_with_its_traceback(monkeypatch):
    import vatools.cli.ls as ls

    def broken(args):
        raise ModuleNotFoundError("No module named 'nonexistent_helper'", name="nonexistent_helper")
    monkeypatch.setattr(ls, "run", broken)
    with pytest.raises(ModuleNotFoundError):
        cli.main(["ls"])


def test_piped_progress_prints_a_line_every_tenth(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    clock = iter(range(0, 1000, 3))          # each item takes 3 s, more than MIN_INTERVAL_S
    monkeypatch.setattr(progress.time, "monotonic", lambda: float(next(clock)))
    assert list(progress.progress(range(20), desc="predict cv", unit="batch")) == list(range(20))
    lines = err.getvalue().splitlines()
    # 20 items: a line at each 10 % step, i.e. after items 2, 4, ..., 20
    assert len(lines) == 10 and lines[0].startswith("predict cv: 10 % (2/20 batch") and "100 % (20/20" in lines[-1]
    err.truncate(0)
    err.seek(0)
    monkeypatch.setattr(progress.time, "monotonic", lambda: 0.0)   # a loop that takes no time stays quiet
    assert list(progress.progress(range(20), desc="fast")) == list(range(20)) and err.getvalue() == ""
    progress.set_quiet(True)
    try:
        monkeypatch.setattr(progress.time, "monotonic", lambda: float(next(clock)))
        assert list(progress.progress(range(5), desc="x")) == list(range(5)) and err.getvalue() == ""
    finally:
        progress.set_quiet(False)


def test_warnings_take_one_line():
    # the CLI installs this formatter and routes warnings through logging ("WARNING py.warnings: ...")
    line = cli._one_line_warning(RuntimeWarning("n = 10 <= d = 16"), RuntimeWarning, "/x/frechet.py", 300)
    assert line == "RuntimeWarning: n = 10 <= d = 16"


def test_every_option_has_help_and_every_subcommand_an_example_that_parses():
    import re
    import shlex

    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, command in sub.choices.items():
        assert command.epilog and command.epilog.startswith("example: "), name
        for action in command._actions:
            assert action.help or action.dest == "help", (name, action.option_strings or action.dest)
        # the example (and its "(or: ...)" alternative) is a valid command line
        for line in re.split(r"\s+\(or: ", command.epilog[len("example: "):].rstrip(")")):
            words = shlex.split(line.split("  (then")[0])
            assert words[0] == "vatools" and words[1] == name
            parser.parse_args(words[1:])


def test_did_you_mean_for_subcommands_and_choices(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["evalute"])
    assert exit_.value.code == 2 and "did you mean 'evaluate'?" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["table", "run", "--layout", "planing"])
    assert "did you mean 'planning'?" in capsys.readouterr().err


def test_an_unknown_token_suggests_the_closest(tmp_path, capsys):
    from vatools import evaluate

    evaluate("constant_velocity", "synthetic", dataset_options={"scenes": 2, "seed": 1}, out=tmp_path / "cv",
             consistency=False, metrics=("planning",))
    assert cli.main(["plot", str(tmp_path / "cv"), "--token", "syn-1-0000-k3"]) == 2
    err = capsys.readouterr().err
    assert "token 'syn-1-0000-k3' is not in the run's per_sample.parquet" in err
    assert "did you mean" in err and "'syn-1-0000-k03'" in err.split("did you mean")[1]
