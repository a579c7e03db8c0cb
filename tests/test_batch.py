"""``scgp-robust batch`` as a job runner: backends, dead workers, resume, correspondence files.

One 50-problem batch (homographies from generated correspondence files, one
of them a CSV of coordinates, one corrupt) runs on every backend, a real
Dask ``LocalCluster`` and a real local Ray instance included, and must give
the sequential run's lines bit for bit (``--no-timing``: without the
timings a line depends on its inputs and options only).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import _batch_jobs  # tests/ is on sys.path, and so on the workers'
import numpy as np
import pytest

import scgp_robust
from scgp_robust.batch import Job, backend_session, read_results, run_jobs
from scgp_robust.cli import main

H_TRUE = np.array([[0.95, 0.08, 12.0], [-0.05, 0.97, 9.0], [1e-4, 5e-5, 1.0]])
N_PROBLEMS = 50
CORRUPT = 25  # the row of the corrupt file
# The directory holding the scgp_robust under test, for subprocesses and Ray
# workers (whatever is installed in the environment).
PACKAGE_ROOT = str(Path(scgp_robust.__file__).resolve().parent.parent)


def _matches(seed: int, n: int = 60) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 640, (n, 2))
    x = np.c_[src, np.ones(n)] @ H_TRUE.T
    dst = x[:, :2] / x[:, 2:] + rng.normal(0, 0.5, (n, 2))
    wrong = rng.random(n) < 0.3
    dst[wrong] = rng.uniform(0, 640, (int(wrong.sum()), 2))
    return src, dst, rng.random(n)


@pytest.fixture(scope="module")
def problems(tmp_path_factory):
    """The folder of the batch and its list (relative paths, as users write them)."""
    d = tmp_path_factory.mktemp("batch")
    names = []
    for i in range(N_PROBLEMS):
        if i == CORRUPT:
            name = "corrupt.npz"
            (d / name).write_bytes(b"PK\x03\x04 cut short")
        elif i == 7:
            name = "m007.csv"
            src, dst, scores = _matches(i)
            np.savetxt(d / name, np.c_[src, dst, scores], delimiter=",",
                       header="x1,y1,x2,y2,score", comments="", fmt="%.17g")
        else:
            name = f"m{i:03d}.npz"
            src, dst, scores = _matches(i)
            np.savez(d / name, src=src, dst=dst, scores=scores)
        names.append(name)
    (d / "list.csv").write_text("matches\n" + "\n".join(names) + "\n")
    return d


def _batch(capsys, problems, out, *extra):
    code = main(["batch", str(problems / "list.csv"), "--task", "homography", "--no-progress",
                 "--no-timing", "--out", str(out), *map(str, extra)])
    _, err = capsys.readouterr()
    return code, err


@pytest.fixture(scope="module")
def expected(problems, tmp_path_factory):
    """The sequential run's file (in input order), written once."""
    out = tmp_path_factory.mktemp("expected") / "sequential.jsonl"
    code = main(["batch", str(problems / "list.csv"), "--task", "homography", "--no-progress",
                 "--no-timing", "--backend", "sequential", "--ordered", "--out", str(out)])
    assert code == 1  # the corrupt row
    return out.read_bytes()


SLOW = (10, 20, 30, 40)  # the rows of the slow problems


@pytest.fixture(scope="module")
def slow_problems(problems, tmp_path_factory):
    """The batch with rows `SLOW` problems that take about half a second each.

    The kill tests need a batch that is still running when they kill it;
    on a fast machine the 50 small problems are done before the test sees
    its third line. In input order nothing past a slow row can be written
    before it ends, and in completion order the slow rows are held back:
    the batch runs for a second or more after its first lines whatever
    the machine's speed, which is more than a loaded machine takes to
    stop it (one slow row of 0.2 s was not, in a CI run with other jobs
    on the same cores).
    """
    import shutil

    d = tmp_path_factory.mktemp("slow_batch")
    for f in problems.iterdir():
        shutil.copy(f, d / f.name)
    for row in SLOW:
        rng = np.random.default_rng(row)
        n = 40_000  # all outliers: the loop runs to its iteration cap
        np.savez(d / f"m{row:03d}.npz", src=rng.uniform(0, 640, (n, 2)),
                 dst=rng.uniform(0, 640, (n, 2)))
    return d


@pytest.fixture(scope="module")
def slow_expected(slow_problems, tmp_path_factory):
    """The sequential run's file of `slow_problems`."""
    out = tmp_path_factory.mktemp("slow_expected") / "sequential.jsonl"
    code = main(["batch", str(slow_problems / "list.csv"), "--task", "homography",
                 "--no-progress", "--no-timing", "--backend", "sequential", "--ordered",
                 "--out", str(out)])
    assert code == 1
    return out.read_bytes()


def _by_index(data: bytes) -> dict[int, bytes]:
    lines = data.splitlines()
    rows = {json.loads(line)["index"]: line for line in lines}
    assert len(rows) == len(lines), "a row was written twice"
    return rows


def test_sequential_batch_is_what_it_should_be(expected, problems):
    rows = [json.loads(line) for line in expected.splitlines()]
    assert [r["index"] for r in rows] == list(range(N_PROBLEMS))
    assert [r["status"] for r in rows].count("ok") == N_PROBLEMS - 1
    bad = rows[CORRUPT]
    assert bad["status"] == "error" and "corrupt.npz: not a readable .npz file" in bad["error"]
    for r in rows:
        assert r["inputs"] == [str(problems / Path(r["inputs"][0]).name)]  # absolute
        assert "time_s" not in r
    corners = np.array([[0, 0, 1], [640, 0, 1], [640, 640, 1], [0, 640, 1]], float).T
    for r in rows[:5]:
        a, b = np.asarray(r["matrix"]) @ corners, H_TRUE @ corners
        assert np.abs(a[:2] / a[2] - b[:2] / b[2]).max() < 2.0  # pixels
        assert r["inliers"] >= 30 and r["quality"]["verdict"] == "reliable"


@pytest.mark.parametrize("backend", ["loky", "threading"])
def test_local_backends_equal_sequential(capsys, problems, expected, tmp_path, backend):
    out = tmp_path / "out.jsonl"
    code, err = _batch(capsys, problems, out, "--backend", backend, "--n-jobs", "2")
    assert code == 1 and "1 of 50 problems failed" in err
    assert _by_index(out.read_bytes()) == _by_index(expected)


def test_ordered_loky_is_the_same_bytes(capsys, problems, expected, tmp_path):
    out = tmp_path / "out.jsonl"
    code, _ = _batch(capsys, problems, out, "--backend", "loky", "--n-jobs", "2", "--ordered")
    assert code == 1 and out.read_bytes() == expected


# --------------------------------------------------------------------------- Dask and Ray


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    distributed = pytest.importorskip("distributed", reason="dask[distributed] not installed")
    import logging

    # Workers started in another folder: relative paths would fail there.
    here = os.getcwd()
    environ = dict(os.environ)
    os.chdir(tmp_path_factory.mktemp("dask-cwd"))
    try:
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1,
                                           dashboard_address="127.0.0.1:0",
                                           silence_logs=logging.CRITICAL)
    finally:
        os.chdir(here)
    try:
        with cluster:
            yield cluster
    finally:
        # The nannies leave their OMP_NUM_THREADS=1 in this process's environment.
        os.environ.clear()
        os.environ.update(environ)


def test_dask_cluster_equals_sequential(capsys, problems, expected, tmp_path, dask_cluster):
    out = tmp_path / "out.jsonl"
    code, err = _batch(capsys, problems, out, "--backend", "dask",
                       "--scheduler", dask_cluster.scheduler_address)
    assert code == 1, err
    assert _by_index(out.read_bytes()) == _by_index(expected)


def test_dask_local_cluster_is_sized_by_n_jobs():
    pytest.importorskip("distributed", reason="dask[distributed] not installed")
    import dask

    # Dask gives up on a task once it was on 1 + allowed-failures dead
    # workers (default 3, each a worker restart), innocent tasks that waited
    # on a dying worker too: 0 keeps the test short, and has innocent rows
    # fail in the parallel round, to be run alone and succeed.
    environ = dict(os.environ)
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
            backend_session("dask", n_jobs=2) as session:
        assert session.workers == 2
        workers = session.client.scheduler_info()["workers"].values()
        assert [w["nthreads"] for w in workers] == [1, 1]
        # A job that kills its worker each time fails alone; the rest of the
        # batch is unaffected.
        jobs = [Job(i, (i, 3)) for i in range(8)]
        out = dict(run_jobs(_batch_jobs.square, jobs, session=session))
    assert sorted(out) == list(range(8))
    assert out[3]["status"] == "error" and "KilledWorker" in out[3]["error"]
    assert all(out[i] == {"status": "ok", "value": i * i} for i in range(8) if i != 3)
    # The nannies' OMP_NUM_THREADS=1 and the like do not outlive the session
    # (they would cap every later n_jobs of this process at one thread).
    assert dict(os.environ) == environ


@pytest.fixture(scope="module")
def ray_instance():
    try:
        import ray
    except ImportError:
        pytest.skip("ray is not installed (pip install 'scgp_robust[ray]'; not every "
                    "platform has wheels)")
    import logging

    if ray.is_initialized():
        ray.shutdown()
    path = os.pathsep.join(p for p in (PACKAGE_ROOT, str(Path(__file__).parent),
                                       os.environ.get("PYTHONPATH")) if p)
    try:
        ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.ERROR,
                 log_to_driver=False, runtime_env={"env_vars": {"PYTHONPATH": path}})
    except Exception as exc:  # pragma: no cover - a platform where Ray cannot start
        pytest.skip(f"a local Ray instance does not start here: {exc}")
    yield ray
    ray.shutdown()


def test_ray_equals_sequential(capsys, problems, expected, tmp_path, ray_instance):
    out = tmp_path / "out.jsonl"
    code, err = _batch(capsys, problems, out, "--backend", "ray")
    assert code == 1, err
    assert _by_index(out.read_bytes()) == _by_index(expected)


# --------------------------------------------------------------------------- dead workers


def test_a_job_that_kills_its_worker_fails_alone():
    jobs = [Job(i, (i, 5)) for i in range(12)]
    deaths = []
    with backend_session("loky", n_jobs=2) as session:
        out = list(run_jobs(_batch_jobs.square, jobs, session=session,
                            on_worker_death=lambda exc, n: deaths.append(type(exc).__name__)))
    results = dict(out)
    assert sorted(results) == list(range(12)) and len(out) == 12
    assert deaths == ["TerminatedWorkerError"]
    assert results[5]["status"] == "error"
    assert "worker failed: TerminatedWorkerError" in results[5]["error"]
    assert "SIGKILL" in results[5]["error"] and "ran alone, 1 time" in results[5]["error"]
    assert all(results[i] == {"status": "ok", "value": i * i} for i in range(12) if i != 5)


def test_a_worker_killed_once_changes_nothing(tmp_path):
    """Killed by something else (the kill does not repeat): every row succeeds, in order."""
    jobs = [Job(i, (i, 4, str(tmp_path))) for i in range(12)]
    with backend_session("loky", n_jobs=2) as session:
        out = list(run_jobs(_batch_jobs.square, jobs, session=session, ordered=True))
    assert out == [(i, {"status": "ok", "value": i * i}) for i in range(12)]
    assert (tmp_path / "4.killed").exists()


def test_every_exception_is_one_rows_error():
    with backend_session("sequential") as session:
        out = dict(run_jobs(_batch_jobs.raising, [Job(i, (i,)) for i in range(5)],
                            session=session))
    assert out[1]["error"] == "internal error: SystemExit: 3"
    assert out[2]["error"] == "internal error: MemoryError: out of memory"
    assert "returned list, not a dict" in out[3]["error"]
    assert out[0]["status"] == out[4]["status"] == "ok"


def _cli(*argv: str, cwd: Path) -> subprocess.Popen:
    """The CLI in a process group of its own, stderr in ``cwd/stderr.txt``.

    A file, not a pipe: the workers inherit it, and a pipe would stay open
    as long as a killed batch's workers live.
    """
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        p for p in (PACKAGE_ROOT, os.environ.get("PYTHONPATH")) if p)}
    with open(cwd / "stderr.txt", "wb") as err:
        return subprocess.Popen([sys.executable, "-m", "scgp_robust.cli", *argv], cwd=cwd,
                                env=env, stdout=subprocess.DEVNULL, stderr=err,
                                start_new_session=True)


def _stderr(cwd: Path) -> str:
    return (cwd / "stderr.txt").read_text()


def _wait_for_lines(path: Path, n: int, proc: subprocess.Popen, timeout: float = 120) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and path.read_bytes().count(b"\n") >= n:
            return
        if proc.poll() is not None:
            pytest.fail(f"the batch ended before {n} lines: {_stderr(path.parent)}")
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    pytest.fail(f"no {n} lines in {timeout} s")


def _loky_workers(pid: int) -> list:
    psutil = pytest.importorskip("psutil")
    return [c for c in psutil.Process(pid).children(recursive=True)
            if "LokyProcess" in " ".join(c.cmdline())]


def test_kill_9_of_a_loky_worker_mid_batch(slow_problems, slow_expected, tmp_path):
    """What an out-of-memory kill looks like: the batch goes on, and loses nothing."""
    problems, expected = slow_problems, slow_expected
    big = tmp_path / "big.csv"  # twice the batch, so that it runs long enough
    rows = [ln for ln in (problems / "list.csv").read_text().splitlines()[1:]]
    big.write_text("\n".join(str(problems / r) for r in rows * 2) + "\n")
    out = tmp_path / "out.jsonl"
    proc = _cli("batch", str(big), "--task", "homography", "--no-progress", "--no-timing",
                "--n-jobs", "2", "--out", str(out), cwd=tmp_path)
    _wait_for_lines(out, 3, proc)
    victims = _loky_workers(proc.pid)
    assert victims, "no loky worker found"
    victims[0].send_signal(signal.SIGKILL)
    assert proc.wait(timeout=300) == 1
    err = _stderr(tmp_path)
    assert "a worker failed (TerminatedWorkerError" in err and "each alone" in err
    assert "2 of 100 problems failed" in err  # the corrupt file, twice
    rows = _by_index(out.read_bytes())
    assert sorted(rows) == list(range(100))
    # Rows 0-49 are the batch itself (rows 50+ have other seeds).
    assert {i: rows[i] for i in range(N_PROBLEMS)} == _by_index(expected)
    statuses = [json.loads(rows[i])["status"] for i in range(100)]
    assert [i for i, st in enumerate(statuses) if st == "error"] == [CORRUPT, CORRUPT + 50]
    assert all(statuses[i] == statuses[i + 50] == "no_model" for i in SLOW)


# --------------------------------------------------------------------------- resume


@pytest.mark.parametrize("ordered", [True, False])
def test_resume_after_a_kill_gives_the_uninterrupted_file(capsys, slow_problems, slow_expected,
                                                        tmp_path, ordered):
    problems, expected = slow_problems, slow_expected
    out = tmp_path / "out.jsonl"
    order = ["--ordered"] if ordered else []
    proc = _cli("batch", str(problems / "list.csv"), "--task", "homography", "--no-progress",
                "--no-timing", "--n-jobs", "2", "--out", str(out), *order, cwd=tmp_path)
    _wait_for_lines(out, 3, proc)
    os.killpg(proc.pid, signal.SIGSTOP)  # frozen at once: what it wrote is what a kill leaves
    os.killpg(proc.pid, signal.SIGKILL)  # the batch and its workers, as a kill of the job does
    proc.wait(timeout=60)
    before = out.read_bytes()
    assert 3 <= before.count(b"\n") < N_PROBLEMS, "the kill came too late to test anything"
    # A torn last line, as a kill in the middle of a write leaves it.
    with open(out, "ab") as fh:
        fh.write(b'{"index": 49, "inputs": ["/tr')
    code, err = _batch(capsys, problems, out, "--resume", "--backend", "loky", "--n-jobs", "2",
                       *order)
    assert code == 1, err
    after = out.read_bytes()
    assert after.startswith(before)  # appended, never rewritten
    if ordered:
        assert after == expected
    else:
        assert _by_index(after) == _by_index(expected)
    # Resuming a complete file runs nothing and changes nothing.
    code, _ = _batch(capsys, problems, out, "--resume", "--backend", "sequential")
    assert code == 1 and out.read_bytes() == after


def test_resume_refuses_another_batch(capsys, problems, expected, tmp_path):
    out = tmp_path / "out.jsonl"
    lines = expected.splitlines()
    row = json.loads(lines[1])  # row 1's result, numbered 0
    row["index"] = 0
    out.write_bytes(json.dumps(row).encode() + b"\n")
    code, err = _batch(capsys, problems, out, "--resume", "--backend", "sequential")
    assert code == 1 and "belongs to another batch" in err and err.count("\n") == 1
    row = json.loads(lines[0])
    row["task"] = "fundamental"
    out.write_bytes(json.dumps(row).encode() + b"\n")
    code, err = _batch(capsys, problems, out, "--resume", "--backend", "sequential")
    assert code == 1 and "is a fundamental result, not homography" in err
    out.write_text("not json\n")
    code, err = _batch(capsys, problems, out, "--resume", "--backend", "sequential")
    assert code == 1 and "line 1 is not a batch result" in err
    assert out.read_text() == "not json\n"
    code = main(["batch", str(problems / "list.csv"), "--task", "homography", "--resume"])
    assert code == 2 and "--resume needs --out" in capsys.readouterr().err


def test_read_results_cuts_only_a_torn_line(tmp_path):
    path = tmp_path / "r.jsonl"
    path.write_bytes(b'{"index": 3, "inputs": ["a"], "status": "ok"}\n\n{"index": 1')
    assert read_results(path) == {3: {"inputs": ["a"], "status": "ok", "task": None}}
    assert path.read_bytes() == b'{"index": 3, "inputs": ["a"], "status": "ok"}\n\n'
    assert read_results(tmp_path / "missing.jsonl") == {}


# --------------------------------------------------------------------------- masks, inputs


def test_save_masks(capsys, problems, tmp_path):
    out, masks = tmp_path / "out.jsonl", tmp_path / "masks"
    code, _ = _batch(capsys, problems, out, "--backend", "sequential", "--save-masks", masks)
    assert code == 1
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    for r in rows:
        if r["status"] == "error":
            assert "mask_file" not in r
            continue
        assert r["mask_file"] == str(masks / f"{r['index']:06d}.npz")
        with np.load(r["mask_file"]) as f:
            assert f["mask"].dtype == bool and f["mask"].shape == (r["matches"],)
            assert np.flatnonzero(f["mask"]).tolist() == r["inlier_indices"]
            np.testing.assert_array_equal(f["matrix"], r["matrix"])
            src, _, _ = _matches(r["index"])
            np.testing.assert_allclose(f["src"], src, rtol=1e-15)
    assert len(list(masks.iterdir())) == N_PROBLEMS - 1  # no .part left over


def test_batch_rows_and_folders_of_correspondence_files(capsys, problems, tmp_path):
    folder = tmp_path / "matches"
    folder.mkdir()
    for name in ("m000.npz", "m001.npz"):
        (folder / name).write_bytes((problems / name).read_bytes())
    code = main(["batch", str(folder), "--task", "homography", "--no-progress", "--backend",
                 "sequential"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert [Path(json.loads(line)["inputs"][0]).name for line in out.splitlines()] == [
        "m000.npz", "m001.npz"]
    bad = tmp_path / "bad.csv"
    bad.write_text("a.png\n")
    code = main(["batch", str(bad), "--task", "homography"])
    err = capsys.readouterr().err
    assert code == 1 and "two images per row, or one correspondence file" in err


def test_relative_csv_gives_absolute_inputs(capsys, problems, tmp_path, monkeypatch):
    monkeypatch.chdir(problems)
    code = main(["batch", "list.csv", "--task", "homography", "--no-progress", "--backend",
                 "sequential", "--no-timing"])
    out, _ = capsys.readouterr()
    assert code == 1
    for line in out.splitlines():
        assert all(os.path.isabs(p) for p in json.loads(line)["inputs"])


# --------------------------------------------------------------------------- single problems


def test_homography_and_fundamental_from_files(capsys, problems, expected, tmp_path):
    rows = [json.loads(line) for line in expected.splitlines()]
    for i in (0, 7):  # .npz and .csv
        code = main(["homography", str(problems / Path(rows[i]["inputs"][0]).name), "--json",
                     "--seed", str(i)])
        res = json.loads(capsys.readouterr().out)
        assert code == 0 and res["matrix"] == rows[i]["matrix"]
    code = main(["homography", str(problems / "m000.npz"), "--save-matrix",
                 str(tmp_path / "H.npy")])
    assert code == 0 and capsys.readouterr().out.startswith("H =")
    assert np.load(tmp_path / "H.npy").shape == (3, 3)
    # Two calibrated views of points in front of both cameras.
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-1, 1, (120, 2)), rng.uniform(4, 8, 120)]
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    c, s = np.cos(0.1), np.sin(0.1)
    R, t = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]), np.array([0.5, 0.0, 0.05])
    x1 = X @ K.T
    x2 = (X @ R.T + t) @ K.T
    x1, x2 = x1[:, :2] / x1[:, 2:], x2[:, :2] / x2[:, 2:]
    x2[:30] = rng.uniform(0, 640, (30, 2))
    np.savez(tmp_path / "f.npz", src=x1, dst=x2)
    code = main(["fundamental", str(tmp_path / "f.npz"), "--json"])
    res = json.loads(capsys.readouterr().out)
    assert code == 0 and res["inliers"] >= 85
    F = np.asarray(res["matrix"])
    residual = np.abs(np.sum(np.c_[x2, np.ones(120)] * (np.c_[x1, np.ones(120)] @ F.T), axis=1))
    assert np.median(residual[30:]) < 1e-3 * np.abs(F).max() * 640


def test_register_from_correspondences(capsys, tmp_path):
    rng = np.random.default_rng(1)
    P = rng.uniform(-1, 1, (300, 3))
    c, s = np.cos(0.5), np.sin(0.5)
    R, t = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), np.array([0.2, -0.3, 0.1])
    Q = P @ R.T + t
    Q[:150] = rng.uniform(-1, 1, (150, 3))  # half of them wrong
    np.savetxt(tmp_path / "c.csv", np.c_[P, Q], delimiter=",")
    np.savez(tmp_path / "c.npz", src=P, dst=Q)
    for name in ("c.csv", "c.npz"):
        code = main(["register", str(tmp_path / name), "--json", "--threshold", "0.01"])
        res = json.loads(capsys.readouterr().out)
        assert code == 0
        T = np.asarray(res["transformation"])
        assert np.abs(T[:3, :3] - R).max() < 1e-6 and np.abs(T[:3, 3] - t).max() < 1e-6
        assert res["inliers"] == 150 and res["inlier_indices"] == list(range(150, 300))
    code = main(["register", str(tmp_path / "c.npz")])
    assert code == 0 and "inliers: 150 of 300 matches" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["homography", "a.png"], "needs two images, or one correspondence file"),
        (["homography", "m.npz", "--out", "m.png"], "--out needs the two images"),
        (["register", "c.npz", "--voxel", "0.1"], "--voxel down-samples clouds"),
        (["register", "c.ply"], "needs two clouds"),
        (["batch", "x.csv", "--task", "plane", "--scheduler", "tcp://h:1"], "--scheduler"),
        (["batch", "x.csv", "--task", "plane", "--retries", "-1"], "integer >= 0"),
    ],
)
def test_bad_usage(capsys, argv, message):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_unreadable_correspondence_file_is_one_line(capsys, problems):
    code = main(["homography", str(problems / "corrupt.npz")])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and "not a readable .npz" in err


# --------------------------------------------------------------------------- threads


def test_workers_run_one_thread_each():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from scgp_robust.pairwise import pairwise_threads

    def limits():
        return pairwise_threads(), sorted(
            (i["filepath"], i["num_threads"]) for i in threadpoolctl.threadpool_info())

    before = limits()
    for backend in ("loky", "sequential"):
        with backend_session(backend, n_jobs=2) as session:
            out = dict(run_jobs(_batch_jobs.threads, [Job(i, (i,)) for i in range(2)],
                                session=session, warm=("sklearn",)))
        for result in out.values():
            assert result["pairwise"] == 1
            assert {n for _api, n in result["libraries"]} == {1}, (backend, result)
        assert limits() == before  # restored once this process's jobs are done


def test_a_backend_that_cannot_start_leaves_out_untouched(capsys, problems, tmp_path,
                                                          monkeypatch):
    out = tmp_path / "out.jsonl"
    out.write_text("earlier results\n")
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import -> ImportError
    code, err = _batch(capsys, problems, out, "--backend", "dask")
    assert code == 1 and "pip install 'scgp_robust[dask]'" in err and err.count("\n") == 1
    assert out.read_text() == "earlier results\n"


def test_plane_masks(capsys, tmp_path):
    from scgp_robust.io import save_point_cloud

    rng = np.random.default_rng(0)
    cloud = np.vstack([np.c_[rng.uniform(-1, 1, (200, 2)), rng.normal(0, 0.002, 200)],
                       rng.uniform(-1, 1, (50, 3))])
    save_point_cloud(tmp_path / "c.ply", cloud)
    (tmp_path / "clouds.csv").write_text("cloud\nc.ply\n")
    code = main(["batch", str(tmp_path / "clouds.csv"), "--task", "plane", "--threshold", "0.01",
                 "--backend", "sequential", "--no-progress", "--save-masks",
                 str(tmp_path / "m")])
    row = json.loads(capsys.readouterr().out)
    assert code == 0
    with np.load(row["mask_file"]) as f:
        assert f["labels"].shape == (250,) and f["mask"].sum() == row["inliers"] >= 200
        np.testing.assert_array_equal(f["mask"], f["labels"] >= 0)
