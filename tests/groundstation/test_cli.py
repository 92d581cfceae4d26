import pytest

from groundstation import cli


def test_every_subcommand_parses_its_own_options():
    for name in cli.COMMANDS:
        with pytest.raises(SystemExit) as exc:
            cli.build_parser([name, "--help"]).parse_args([name, "--help"])
        assert exc.value.code == 0, name


def test_only_the_chosen_subcommand_gets_options(capsys):
    args = cli.build_parser(["takeoff", "--alt", "5"]).parse_args(["takeoff", "--alt", "5"])
    assert args.command == "takeoff" and args.alt == 5.0
    with pytest.raises(SystemExit):
        cli.build_parser(["--help"]).parse_args(["--help"])
    out = capsys.readouterr().out
    assert all(name in out for name in cli.COMMANDS)


def test_errors_exit_2_with_the_command_named(capsys):
    assert cli.main(["formation", "set", "v", "--zenoh", "not an endpoint or file"]) == 2
    assert "groundstation formation: error:" in capsys.readouterr().err
