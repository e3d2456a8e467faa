"""kdfvote.cli.main: the command's entry point. Errors are one line (``kdfvote: error: ...``),
exit status 2 for a usage error and 1 for a failure, ``--debug`` shows the traceback, and a bare
``kdfvote`` shows the usage line and the commands."""

from __future__ import annotations

import pytest

from kdfvote.cli import main
from kdfvote.cli.main import COMMANDS

from conftest import require


class TestUsage:
    def _err(self, capsys) -> list[str]:
        return capsys.readouterr().err.strip().splitlines()

    def test_bare_kdfvote_lists_the_commands(self, capsys):
        assert main([]) == 2
        assert main(["-q"]) == 2  # global options alone are no command either
        err = capsys.readouterr().err
        first = err.split("\n\n")[0]
        assert first.startswith("usage: kdfvote") and "COMMAND" in first
        for name, (_, help_text) in COMMANDS.items():
            assert name in err and help_text.split()[0] in err, name
        assert "kdfvote: error" not in err

    def test_usage_errors_exit_2(self, capsys):
        assert main(["nope"]) == 2
        assert main(["demo", "--sigma", "abc"]) == 2
        err = self._err(capsys)
        assert len(err) == 2 and all(e.startswith("kdfvote: error:") for e in err)

    def test_train_out_under_a_file(self, tmp_path, capsys):
        require("torch")
        require("torchvision")
        (tmp_path / "f").write_text("x")
        rc = main(["train", "--out", str(tmp_path / "f" / "run"), "--no-progress"])
        err = self._err(capsys)
        assert rc in (1, 2) and err[0].startswith("kdfvote: error:") and "out" in err[0]

    @pytest.mark.parametrize(
        "argv, flag",
        [
            (["--steps", "0"], "max_steps"),
            (["--steps", "-2"], "max_steps"),
            (["--batch-size", "0"], "batch_size"),
            (["--log-every", "0"], "log_every"),
        ],
    )
    def test_train_usage_errors(self, tmp_path, capsys, argv, flag):
        require("torch")
        require("torchvision")

        assert main(["train", "--out", str(tmp_path / "r"), "--no-progress", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("kdfvote: error:") and flag in err[0]
        assert not (tmp_path / "r").exists()

    def test_eval_limit_must_be_positive(self, capsys):
        assert main(["eval", "x.pt", "--bop", "nowhere", "--limit", "-1"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--limit" in err[0]
        from kdfvote.evaluation.run import evaluate

        with pytest.raises(ValueError, match="limit"):
            evaluate({}, [], limit=0, progress=False)

    def test_debug_shows_the_traceback(self, tmp_path, capsys):
        argv = ["predict", str(tmp_path / "none.pt"), "x.png", "--K", "500,500,320,240"]
        assert main([*argv, "--out", str(tmp_path / "o")]) != 0
        assert "Traceback" not in capsys.readouterr().err
        assert main([*argv, "--out", str(tmp_path / "o"), "--debug"]) != 0
        err = capsys.readouterr().err
        assert "Traceback" in err and err.strip().splitlines()[-1].startswith("kdfvote: error:")
