"""The command line's errors (issue 9, item 15): each is one line on
stderr and a non-zero exit, never a traceback; an output series is not
written over silently. Tiny models (cube n=2, scheme B) keep these fast."""
import numpy as np
import pytest

from volspring import shapes, save
from volspring.apps.cli import main

TINY = ["--shape", "cube", "--n", "2", "--scheme", "B", "--quiet"]


def _error(capsys, argv, *needles, code=2):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == code, (argv, rc, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err and "error:" in lines[0], err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def test_out_onto_a_special_file_is_refused(capsys, tmp_path):
    _error(capsys, ["simulate", *TINY, "--steps", "1", "--out", "/dev/null"], "/dev/null", "not a regular file")
    (tmp_path / "dir.pvd").mkdir()
    _error(capsys, ["simulate", *TINY, "--steps", "1", "--out", str(tmp_path / "dir.pvd")], "not a regular file")
    (tmp_path / "file").write_text("")
    _error(capsys, ["simulate", *TINY, "--steps", "1", "--out", str(tmp_path / "file" / "x.pvd")],
           "is not a folder")
    # A folder that does not exist yet is made.
    assert main(["simulate", *TINY, "--steps", "1", "--out", str(tmp_path / "new" / "run.pvd")]) == 0
    assert (tmp_path / "new" / "run.pvd").is_file()
    _error(capsys, ["simulate", *TINY, "--steps", "1", "--out", "/proc/x.pvd"], "cannot write in /proc")


def test_report_outputs_onto_special_files_are_refused_before_any_work(capsys, tmp_path):
    _error(capsys, ["figure6", "--out", "/dev/null"], "/dev/null", "not a regular file")
    (tmp_path / "file").write_text("")
    _error(capsys, ["figure6", "--out", str(tmp_path / "file" / "f.png")], "is not a folder")
    _error(capsys, ["validate", "--out", "/dev/null"], "/dev/null", "not a directory")
    _error(capsys, ["validate", "--out", "/proc/report"], "cannot write in /proc")


def test_a_second_run_onto_a_series_is_refused_unless_overwrite(capsys, tmp_path):
    out = tmp_path / "series.pvd"
    assert main(["simulate", *TINY, "--steps", "4", "--frames", "4", "--out", str(out)]) == 0
    frames = tmp_path / "series_frames"
    assert len(list(frames.glob("*.vtu"))) == 4
    capsys.readouterr()
    _error(capsys, ["simulate", *TINY, "--steps", "2", "--frames", "1", "--out", str(out)],
           "already exists", "--overwrite")
    assert len(list(frames.glob("*.vtu"))) == 4  # untouched
    assert main(["simulate", *TINY, "--steps", "2", "--frames", "1", "--out", str(out), "--overwrite"]) == 0
    left = sorted(p.name for p in frames.glob("*.vtu"))
    assert left == ["series_000000.vtu"], left  # no stale frames of the first run
    assert out.read_text().count("<DataSet") == 1


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--steps", "-5"], "--steps: -5 must be >= 1"),
    (["simulate", "--steps", "0"], "--steps: 0 must be >= 1"),
    (["simulate", "--frames", "0"], "--frames"),
    (["simulate", "--dt", "-1"], "--dt"),
    (["simulate", "--dt", "nan"], "--dt"),
    (["simulate", "--n", "0"], "--n"),
    (["simulate", "--size", "0"], "--size"),
    (["simulate", "--fix-below", "0"], "--fix-below"),
    (["simulate", "--fix-below", "1.5"], "--fix-below"),
    (["simulate", "--steps", "many"], "not a whole number"),
    (["bench", "--steps", "0"], "--steps: 0 must be >= 1"),
    (["demo", "--port", "99999"], "--port: 99999 must be in [1, 65535]"),
    (["demo", "--port", "0"], "--port"),
    (["frobnicate"], "invalid choice"),
])
def test_bad_numbers_are_one_line_errors(capsys, argv, needle):
    _error(capsys, argv, needle)


def test_fix_below_that_fixes_no_node_is_refused(capsys, tmp_path):
    p = tmp_path / "cube.obj"
    save(shapes.cube(n=2, size=0.1), p)  # z from -0.05: 1e-20 of the height adds nothing
    _error(capsys, ["simulate", "--shape", str(p), "--scheme", "B", "--steps", "1", "--quiet",
                    "--fix-below", "1e-20"], "--fix-below 1e-20 fixes no node")
    assert main(["simulate", "--shape", str(p), "--scheme", "B", "--steps", "1", "--quiet",
                 "--fix-below", "0.5"]) == 0


def test_bad_mesh_file_is_one_line(capsys, tmp_path):
    p = tmp_path / "open.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\n")
    line = _error(capsys, ["info", "--shape", str(p), "--scheme", "B"], "open.obj", "open boundary")
    assert "\n" not in line
    _error(capsys, ["info", "--shape", str(tmp_path / "missing.obj"), "--scheme", "B"], "no such file")


def test_an_unexpected_exception_is_one_line_too(capsys, monkeypatch):
    import volspring.apps.cli as cli

    def boom(args):
        raise KeyError("surprise")

    monkeypatch.setattr(cli, "cmd_info", boom)
    # main() binds the handler when it builds the parser, so the patch applies
    _error(capsys, ["info"], "KeyError", "surprise", code=1)


def test_help_exits_zero(capsys):
    assert main(["simulate", "--help"]) == 0
    assert "--overwrite" in capsys.readouterr().out
