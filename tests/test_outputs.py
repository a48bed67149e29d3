"""Every command that writes (simulate, sweep, report, schema, studies copy) refuses a path
it may not write with one line and exit code 2, leaves nothing behind, and never loses or
overwrites what is there (README: Outputs)."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
from contextlib import contextmanager
from pathlib import Path

import pandas as pd
import pytest

from escooter_cli import outputs
from escooter_cli.errors import OutputError

from .conftest import STUDIES
from .procs import dead_pid, escooter_command

STUDY = STUDIES / "steady_circle.yaml"


def listing(root: Path) -> list[str]:
    """Everything under root (hidden files included), to show that nothing was created."""
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@pytest.fixture(scope="module")
def det_study(tmp_path_factory) -> Path:
    from typer.testing import CliRunner

    from escooter_cli.cli import app

    out = tmp_path_factory.mktemp("det") / "det"
    res = CliRunner().invoke(app, ["simulate", str(STUDY), "--out", str(out)], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return out


def writers(det: Path) -> dict:
    """argv of each writing command for an output path (report: an HTML file)."""
    return {
        "simulate": lambda t: ["simulate", STUDY, "--out", t],
        "sweep": lambda t: ["sweep", "param", STUDY, "--key", "scooter.com_height", "--values", "0.5,0.6",
                            "--out", t],
        "report": lambda t: ["report", det, "--out", t],
        "schema": lambda t: ["schema", "--out", t],
        "studies copy": lambda t: ["studies", "copy", "paper", t],
    }


def named(writer: str, base: str) -> str:
    return base + ".html" if writer == "report" else base


WRITERS = ["simulate", "sweep", "report", "schema", "studies copy"]


def assert_refused(res, root: Path, before: list[str], *words: str) -> None:
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error: ")]
    assert res.exit_code == 2, (res.exit_code, res.output, res.stderr)
    # one line says what is wrong (progress lines of a study may come before it)
    assert len(errors) == 1 and lines[-1] == errors[0], res.stderr
    for w in words:
        assert w in errors[0], (w, errors[0])
    assert listing(root) == before, "something was created or left behind"


@contextmanager
def read_only(path: Path):
    """Make path read-only for this user. As root, permission bits do not stop writes:
    then the immutable attribute (chattr +i) is used where the file system has it, else
    the test is skipped."""
    if os.geteuid() != 0:
        mode = path.stat().st_mode
        path.chmod(0o555 if path.is_dir() else 0o444)
        try:
            yield
        finally:
            path.chmod(mode)
        return
    chattr = shutil.which("chattr")
    if chattr is None or subprocess.run([chattr, "+i", str(path)], capture_output=True).returncode != 0:
        pytest.skip("running as root, and this file system has no immutable attribute (chattr +i)")
    try:
        yield
    finally:
        subprocess.run([chattr, "-i", str(path)], check=True)


# ----------------------------------------------------------------------------- hostile paths


@pytest.mark.slow
@pytest.mark.parametrize("writer", [w for w in WRITERS if w != "studies copy"])
@pytest.mark.parametrize("given", [".", "", ".."])
def test_dot_empty_and_dotdot_are_refused(writer, given, det_study, cli, tmp_path, monkeypatch):
    # (studies copy takes a directory as its destination: "." is where it copies to).
    # The current directory is empty (nothing to refuse it for), and its parent holds an
    # earlier output: --force must not replace the directory the command runs in.
    work = tmp_path / "work"
    work.mkdir()
    (tmp_path / "manifest.json").write_text(json.dumps({"tool": "escooter", "kind": "simulate"}))
    monkeypatch.chdir(work)
    before = listing(tmp_path)
    res = cli(*writers(det_study)[writer](given), "--force")
    assert_refused(res, tmp_path, before)


@pytest.mark.slow
@pytest.mark.parametrize("writer", WRITERS)
def test_a_path_under_a_regular_file_is_refused(writer, det_study, cli, tmp_path):
    (tmp_path / "afile").write_text("x")
    before = listing(tmp_path)
    res = cli(*writers(det_study)[writer](tmp_path / "afile" / named(writer, "out")))
    assert_refused(res, tmp_path, before, "afile", "not a directory")


@pytest.mark.slow
@pytest.mark.parametrize("writer", WRITERS)
def test_a_read_only_parent_is_refused(writer, det_study, cli, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    before = listing(tmp_path)
    with read_only(ro):
        res = cli(*writers(det_study)[writer](ro / named(writer, "out")))
    assert_refused(res, tmp_path, before)


@pytest.mark.slow
@pytest.mark.parametrize("writer", WRITERS)
def test_a_read_only_target_is_not_replaced(writer, det_study, cli, tmp_path):
    w = writers(det_study)[writer]
    target = tmp_path / named(writer, "out")
    assert cli(*w(target)).exit_code == 0
    before = listing(tmp_path)
    with read_only(target):
        res = cli(*w(target), "--force")
    assert_refused(res, tmp_path, before)


@pytest.mark.slow
@pytest.mark.parametrize("writer", WRITERS)
def test_a_dangling_symlink_is_refused(writer, det_study, cli, tmp_path):
    link = tmp_path / named(writer, "link")
    link.symlink_to(tmp_path / "nowhere")
    before = listing(tmp_path)
    res = cli(*writers(det_study)[writer](link), "--force")
    assert_refused(res, tmp_path, before, "symbolic link")
    assert link.is_symlink() and not (tmp_path / "nowhere").exists()


@pytest.mark.slow
@pytest.mark.parametrize("writer", WRITERS)
def test_a_symlink_to_an_earlier_output_is_refused_even_with_force(writer, det_study, cli, tmp_path):
    w = writers(det_study)[writer]
    real = tmp_path / named(writer, "real")
    assert cli(*w(real)).exit_code == 0
    link = tmp_path / named(writer, "link")
    link.symlink_to(real.name)
    before = listing(tmp_path)
    res = cli(*w(link), "--force")
    assert_refused(res, tmp_path, before, "symbolic link", "give the path itself")
    assert link.is_symlink() and os.readlink(link) == real.name


@pytest.mark.slow
@pytest.mark.parametrize("writer", WRITERS)
def test_a_name_longer_than_the_file_system_allows_is_refused(writer, det_study, cli, tmp_path):
    before = listing(tmp_path)
    res = cli(*writers(det_study)[writer](tmp_path / named(writer, "n" * 300)))
    assert_refused(res, tmp_path, before, "bytes long; the file system allows at most")


@pytest.mark.slow
@pytest.mark.parametrize("writer", WRITERS)
def test_a_long_name_that_fits_gets_temporaries_that_fit(writer, det_study, cli, tmp_path):
    # the temporary sibling adds ".tmp-PID-NS" to the name: it must still fit
    target = tmp_path / named(writer, "n" * 240)
    res = cli(*writers(det_study)[writer](target))
    assert res.exit_code == 0, res.stderr
    assert target.exists() and not [p for p in listing(tmp_path) if p.startswith(".")]


def _full_disk(monkeypatch):
    """Every write into a temporary of escooter fails as on a full disk (OSError 28)."""
    def fail_if_temporary(path):
        if ".tmp-" in str(path):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    real_csv, real_text, real_bytes = pd.DataFrame.to_csv, Path.write_text, Path.write_bytes

    def to_csv(self, path=None, *a, **k):
        fail_if_temporary(path)
        return real_csv(self, path, *a, **k)

    def write_text(self, *a, **k):
        fail_if_temporary(self)
        return real_text(self, *a, **k)

    def write_bytes(self, *a, **k):
        fail_if_temporary(self)
        return real_bytes(self, *a, **k)

    monkeypatch.setattr(pd.DataFrame, "to_csv", to_csv)
    monkeypatch.setattr(Path, "write_text", write_text)
    monkeypatch.setattr(Path, "write_bytes", write_bytes)


@pytest.mark.slow
@pytest.mark.parametrize("writer", WRITERS)
def test_a_full_disk_is_one_line_and_leaves_no_temporary(writer, det_study, cli, tmp_path, monkeypatch):
    w = writers(det_study)[writer]
    target = tmp_path / named(writer, "out")
    before = listing(tmp_path)
    _full_disk(monkeypatch)
    res = cli(*w(target))
    assert_refused(res, tmp_path, before, "No space left on device")


@pytest.mark.slow
@pytest.mark.parametrize("writer", WRITERS)
def test_a_full_disk_keeps_the_earlier_output(writer, det_study, cli, tmp_path, monkeypatch):
    w = writers(det_study)[writer]
    target = tmp_path / named(writer, "out")
    assert cli(*w(target)).exit_code == 0
    before = listing(tmp_path)
    _full_disk(monkeypatch)
    res = cli(*w(target), "--force")
    assert_refused(res, tmp_path, before, "No space left on device")


def test_a_full_disk_when_the_temporary_directory_is_made(cli, tmp_path, monkeypatch):
    real = os.mkdir

    def mkdir(path, *a, **k):
        if ".tmp-" in str(path):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(path, *a, **k)

    monkeypatch.setattr(os, "mkdir", mkdir)
    before = listing(tmp_path)
    res = cli("simulate", STUDY, "--out", tmp_path / "new" / "out")
    assert_refused(res, tmp_path, before, "No space left on device")


# ----------------------------------------------------------------------------- lost or overwritten data


@pytest.mark.slow
def test_a_second_run_writing_the_same_output_is_refused(cli, tmp_path, monkeypatch):
    """Two runs at once without --force: the second is refused, the first one's output is whole."""
    import escooter_cli.simulation as simulation

    out = tmp_path / "o"
    real = simulation.simulate
    second = {}

    def simulate_while_another_run_starts(sc):
        if not second:  # while this run is under way, start another one on the same --out
            second["res"] = subprocess.run([*escooter_command(), "simulate", str(STUDY), "--out", str(out)],
                                           capture_output=True, text=True, timeout=600)
        return real(sc)

    monkeypatch.setattr(simulation, "simulate", simulate_while_another_run_starts)
    res = cli("simulate", STUDY, "--out", out)
    assert res.exit_code == 0, res.stderr
    other = second["res"]
    assert other.returncode == 2 and "another escooter process" in other.stderr, other.stderr
    assert "Traceback" not in other.stderr
    assert json.loads((out / "manifest.json").read_text())["kind"] == "simulate"
    assert not [p for p in listing(tmp_path) if p.startswith(".")]


@pytest.mark.slow
def test_a_file_created_in_out_during_the_run_is_kept(cli, tmp_path, monkeypatch):
    import escooter_cli.simulation as simulation

    out = tmp_path / "o"
    real = simulation.simulate

    def simulate_while_the_user_writes_there(sc):
        out.mkdir()
        (out / "mine.txt").write_text("precious")
        return real(sc)

    monkeypatch.setattr(simulation, "simulate", simulate_while_the_user_writes_there)
    res = cli("simulate", STUDY, "--out", out)
    assert res.exit_code == 2 and "created by something else while this run was writing" in res.stderr
    assert listing(tmp_path) == ["o", "o/mine.txt"] and (out / "mine.txt").read_text() == "precious"


@pytest.mark.slow
def test_a_file_added_to_an_earlier_output_during_a_forced_run_is_kept(cli, tmp_path, monkeypatch):
    import escooter_cli.simulation as simulation

    out = tmp_path / "o"
    assert cli("simulate", STUDY, "--out", out).exit_code == 0
    (out / "stale.csv").write_text("old\n")  # there before the run: --force may remove it
    real = simulation.simulate

    def simulate_while_the_user_writes_there(sc):
        (out / "notes.txt").write_text("written during the run")
        return real(sc)

    monkeypatch.setattr(simulation, "simulate", simulate_while_the_user_writes_there)
    res = cli("simulate", STUDY, "--out", out, "--force")
    assert res.exit_code == 2 and "changed while this run was writing (new: notes.txt)" in res.stderr
    assert (out / "notes.txt").read_text() == "written during the run" and (out / "stale.csv").exists()
    assert not [p for p in listing(tmp_path) if p.startswith(".")]
    monkeypatch.undo()
    (out / "notes.txt").unlink()
    res = cli("simulate", STUDY, "--out", out, "--force")
    assert res.exit_code == 0 and not (out / "stale.csv").exists()


@pytest.mark.slow
def test_temporaries_of_a_killed_run_are_removed_and_named(cli, tmp_path):
    pid = dead_pid()
    half = tmp_path / f".o.tmp-{pid}-123"
    half.mkdir()
    (half / "timeseries.csv").write_text("half a table")
    moved = tmp_path / f".o.old-{pid}-456"  # an earlier output moved aside, then the run was killed
    moved.mkdir()
    (moved / "manifest.json").write_text("{}")
    res = cli("simulate", STUDY, "--out", tmp_path / "o")
    assert res.exit_code == 0, res.stderr
    assert not half.exists() and f"removed {half}" in res.stderr
    assert moved.exists() and f"{moved} holds an earlier output" in res.stderr


@pytest.mark.slow
def test_siblings_that_are_links_are_never_followed(cli, tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "keep.txt").write_text("keep")
    (tmp_path / ".o.lock").symlink_to(victim / "keep.txt")
    res = cli("simulate", STUDY, "--out", tmp_path / "o")
    assert res.exit_code == 2 and "lock file" in res.stderr and "not a regular file" in res.stderr
    assert (victim / "keep.txt").read_text() == "keep"
    (tmp_path / ".o.lock").unlink()
    stale = tmp_path / f".o.tmp-{dead_pid()}-1"
    stale.symlink_to(victim)
    res = cli("simulate", STUDY, "--out", tmp_path / "o")
    assert res.exit_code == 0 and not os.path.lexists(stale)
    assert (victim / "keep.txt").read_text() == "keep"


def test_studies_copy_trailing_slash_means_a_directory(cli, tmp_path):
    res = cli("studies", "copy", "paper", f"{tmp_path / 'new'}/")
    assert res.exit_code == 0, res.stderr
    assert (tmp_path / "new" / "paper.yaml").read_text() == (STUDIES / "paper.yaml").read_text()
    (tmp_path / "afile").write_text("mine")
    res = cli("studies", "copy", "paper", f"{tmp_path / 'afile'}/", "--force")
    assert res.exit_code == 2 and "not a directory" in res.stderr
    assert (tmp_path / "afile").read_text() == "mine"


@pytest.mark.slow
@pytest.mark.parametrize("writer", ["schema", "studies copy"])
def test_no_file_is_overwritten_without_force_and_nothing_but_a_regular_file_with_it(writer, det_study, cli,
                                                                                      tmp_path):
    w = writers(det_study)[writer]
    target = tmp_path / "mine.yaml"
    target.write_text("precious")
    res = cli(*w(target))
    assert res.exit_code == 2 and "add --force" in res.stderr and target.read_text() == "precious"
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    res = cli(*w(fifo), "--force")
    assert res.exit_code == 2 and "a FIFO" in res.stderr
    assert fifo.exists() and not fifo.is_file()
    (tmp_path / "adir.yaml").mkdir()
    res = cli(*w(tmp_path / "adir.yaml"), "--force") if writer == "schema" else \
        cli("studies", "copy", "adir", tmp_path, "--force")
    assert res.exit_code == 2
    assert (tmp_path / "adir.yaml").is_dir()
    res = cli(*w(target), "--force")
    assert res.exit_code == 0 and target.read_text() != "precious"


def test_check_path_is_the_one_mechanism(tmp_path):
    """The library call behind every writer: one line naming the option and the path."""
    with pytest.raises(OutputError, match=r"^--out \.: names the current directory"):
        outputs.check_path(".", "--out", "dir")
    with pytest.raises(OutputError, match=r"^--kd-map x/\.\.: names a parent directory"):
        outputs.check_path("x/..", "--kd-map", "file")
    t = outputs.check_path(tmp_path / "fresh", "--out", "dir")
    assert t.before is None and t.final == tmp_path / "fresh"


@pytest.mark.slow
def test_the_real_command_refuses_without_a_traceback(tmp_path):
    """The same through the installed command, as a user meets it."""
    (tmp_path / "afile").write_text("x")
    for args in (["simulate", STUDY, "--out", tmp_path / "afile" / "o"], ["schema", "--out", ""],
                 ["report", tmp_path, "--out", tmp_path / "afile" / "r.html"]):
        res = subprocess.run([*escooter_command(), *map(str, args)], capture_output=True, text=True, timeout=600,
                             cwd=tmp_path)
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert listing(tmp_path) == ["afile"]


# ----------------------------------------------------------------------------- the tables' text


def _awkward_table(n: int = 40_000):
    """Every kind of column the tables have, with the values whose text is easy to get
    wrong: nan, +-inf, -0.0, tiny and huge numbers, integers beyond 10 digits, nullable
    flags and counts with missing values, text with commas, quotes and newlines."""
    import numpy as np

    rng = np.random.default_rng(5)
    x = rng.normal(size=n) * 10.0 ** rng.integers(-12, 14, size=n)
    x[:8] = [np.nan, np.inf, -np.inf, -0.0, 0.0, 1e-300, 123456789012.0, 0.1]
    flags = pd.array(rng.integers(0, 3, size=n), dtype="Int64").map({0: False, 1: True, 2: None})
    text = np.array(["a", 'say "hi"', "x,y", "two\nlines", "", "PDFLU"], dtype=object)[rng.integers(0, 6, size=n)]
    return pd.DataFrame({
        "run": np.arange(n) - 1, "value_rad": x, "controller": pd.array(text, dtype="str"),
        "fallen": rng.random(n) < 0.5, "violated": pd.array(flags, dtype="boolean"),
        "count": pd.array(np.where(rng.random(n) < 0.1, None, rng.integers(0, 9, size=n)), dtype="Int64"),
        "note": pd.Series(text).where(rng.random(n) < 0.7, None).to_numpy(dtype=object),
        "ratio": np.where(rng.random(n) < 0.2, np.nan, rng.random(n)),
    })


@pytest.mark.parametrize("header", [True, False])
def test_tables_are_written_as_pandas_writes_them(header):
    """write_csv gives byte for byte the text of DataFrame.to_csv(float_format="%.10g"), the
    tables' writer before it, across its blocks of rows and for every kind of column."""
    import io

    from escooter_cli import outputs

    frame = _awkward_table()
    want = frame.to_csv(index=False, header=header, float_format="%.10g")
    buf = io.StringIO(newline="")
    outputs.write_csv(buf, frame, header=header)
    assert len(frame) > outputs.CSV_ROWS
    assert buf.getvalue() == want
    for part in (frame.iloc[:0], frame.iloc[:, :1], frame.iloc[:, [4]].iloc[:50], frame.iloc[:3, :0]):
        buf = io.StringIO(newline="")
        outputs.write_csv(buf, part, header=header)
        assert buf.getvalue() == part.to_csv(index=False, header=header, float_format="%.10g")
