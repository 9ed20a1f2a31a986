"""One exception per failure kind, on the builtin that fits; the shell turns mavhealth's own errors into
one line and exit 2, and lets a bug show its traceback."""

import pytest

from mavhealth import cli
from mavhealth.errors import BadMessage, ConfigError, InputError, MavhealthError, MismatchError, UsageError


def test_each_kind_is_a_mavhealth_error_and_the_builtin_that_fits():
    assert issubclass(InputError, OSError) and issubclass(ConfigError, ValueError)
    for kind in (UsageError, MismatchError, BadMessage):
        assert issubclass(kind, MavhealthError) and issubclass(kind, ValueError)
        assert not issubclass(kind, OSError)  # a conflict is not an input/output failure


def test_a_bad_fault_for_the_demo_is_one_line_and_exit_2(capsys):
    assert cli.main(["demo", "--fault", "9:step:0.4@1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mavhealth: --fault:") and "Traceback" not in err


def test_a_bug_is_not_hidden_behind_exit_2(monkeypatch, tmp_path):
    """cli.main turned every ValueError into 'exit 2' and one line, hiding bugs."""
    def broken(args):
        raise ValueError("an internal bug")

    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    for action in parser._subparsers._group_actions[0].choices.values():
        action.set_defaults(func=broken)
    with pytest.raises(ValueError, match="an internal bug"):
        cli.main(["replay", str(tmp_path / "x.tlog")])
