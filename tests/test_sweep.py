"""Sweeps: local workers and a Dask cluster agree; a killed sweep resumes; failures are recorded."""

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from softctl.sweep import Case, grid_cases, run_sweep

FIGURES = ("mae_mm", "std_mm", "matrices_initial", "matrices_final", "parameters_mean", "n_params")


def small_cases(n_stiffness=3):
    values = [0.3 + 0.1 * i for i in range(n_stiffness)]
    return grid_cases(plant="finger", grid={"bending_stiffness": values},
                      controllers=["adapj", "jacobian"], task="tuning", seeds=[0, 1])


def figures(results):
    return [{k: r.get(k) for k in FIGURES} | {"id": r["id"]} for r in results]


def free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_real_dask_scheduler_with_workers_gives_what_local_workers_give(tmp_path):
    """`dask scheduler` and two `dask worker` processes on loopback against joblib, on the noisy
    finger (where the Jacobian's probing and MPC's warm start once made runs differ)."""
    pytest.importorskip("distributed")
    cases = grid_cases(plant="finger", grid={"bending_stiffness": [0.3, 0.5]},
                       controllers=["adapj", "jacobian", "mpc"], task="tuning", seeds=[0, 1],
                       plant_options={"noise_std": 0.2})
    local = run_sweep(cases, tmp_path / "local", n_jobs=2, progress=False)
    again = run_sweep(cases, tmp_path / "local-again", n_jobs=1, progress=False)
    address = f"tcp://127.0.0.1:{free_port()}"
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
                               "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-dashboard",
                                           "--host", "127.0.0.1"],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
        remote = run_sweep(cases, tmp_path / "dask", scheduler=address, progress=False)
    finally:
        for proc in procs[::-1]:
            proc.terminate()
            proc.wait(timeout=30)
    assert [r["status"] for r in local] == ["ok"] * len(cases)
    assert figures(local) == figures(again) == figures(remote)


def test_a_failing_case_is_recorded_and_the_sweep_goes_on(tmp_path):
    cases = small_cases(1)[:2] + [Case("finger", {"no_such_parameter": 1.0}, "adapj", "tuning")]
    results = run_sweep(cases, tmp_path, n_jobs=1, progress=False)
    assert [r["status"] for r in results] == ["ok", "ok", "failed"]
    assert "no_such_parameter" in results[2]["error"]
    # the failure is tried again next time; the successes are not
    before = (tmp_path / "cases" / f"{cases[0].id}.json").read_text()
    again = run_sweep(cases, tmp_path, n_jobs=1, progress=False)
    assert again[2]["status"] == "failed"
    assert (tmp_path / "cases" / f"{cases[0].id}.json").read_text() == before


def test_a_killed_sweep_resumes_with_only_the_missing_cases(tmp_path):
    config = tmp_path / "sweep.toml"
    config.write_text('plant = "finger"\ntask = "tuning"\ncontrollers = ["adapj", "jacobian"]\n'
                      'seeds = [0, 1, 2]\n[grid]\nbending_stiffness = [0.3, 0.4, 0.5, 0.6]\n')
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "softctl.cli", "sweep", str(config), "--out", str(out),
                             "--n-jobs", "1", "--no-progress"], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    folder = out / "cases"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(folder.glob("*.json"))) < 4:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = {p.name: p.read_text() for p in folder.glob("*.json")}
    assert 4 <= len(finished) < 24
    import tomllib

    from softctl.sweep import cases_from_config
    cases = cases_from_config(tomllib.loads(config.read_text()))
    results = run_sweep(cases, out, n_jobs=1, progress=False)
    assert len(results) == 24 and all(r["status"] == "ok" for r in results)
    for name, text in finished.items():   # nothing that had finished ran again
        assert (folder / name).read_text() == text
    assert not list(folder.glob("*.tmp*"))


def _certificates(folder):
    """A CA and one certificate it signed for 127.0.0.1 (openssl), as a lab cluster would have."""
    run = lambda *cmd: subprocess.run(cmd, cwd=folder, check=True, capture_output=True)
    run("openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem",
        "-days", "1", "-subj", "/CN=softctl test CA")
    run("openssl", "req", "-newkey", "rsa:2048", "-nodes", "-keyout", "node.key", "-out", "node.csr",
        "-subj", "/CN=127.0.0.1")
    (folder / "san.ext").write_text("subjectAltName=IP:127.0.0.1\n")
    run("openssl", "x509", "-req", "-in", "node.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
        "-out", "node.pem", "-days", "1", "-extfile", "san.ext")
    return folder / "ca.pem", folder / "node.pem", folder / "node.key"


def test_a_sweep_on_a_tls_cluster_with_the_certificate_options(tmp_path):
    """`dask scheduler` and a worker with TLS on loopback; `softctl sweep --scheduler tls://...` with
    --tls-ca-file/--tls-cert/--tls-key runs the cases; a client without certificates is refused."""
    pytest.importorskip("distributed")
    if shutil.which("openssl") is None:
        pytest.skip("needs openssl to make certificates")
    ca, cert, key = _certificates(tmp_path)
    tls = ["--tls-ca-file", str(ca), "--tls-cert", str(cert), "--tls-key", str(key)]
    address = f"tls://127.0.0.1:{free_port()}"
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
                               "--protocol", "tls", "--no-dashboard", *tls],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    config = tmp_path / "sweep.toml"
    config.write_text('plant = "finger"\ntask = "tuning"\ncontrollers = ["adapj"]\nseeds = [0]\n'
                      '[grid]\nbending_stiffness = [0.3, 0.5]\n')
    try:
        procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-dashboard",
                                       "--host", "127.0.0.1", *tls],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        from softctl.sweep import tls_security
        with Client(address, security=tls_security(ca, cert, key), timeout=60) as client:
            client.wait_for_workers(1, timeout=60)
        with pytest.raises((OSError, TimeoutError)):       # no certificate: no connection
            Client(address.replace("tls://", "tcp://"), timeout=3)
        done = subprocess.run([sys.executable, "-m", "softctl.cli", "sweep", str(config), "--out",
                               str(tmp_path / "out"), "--scheduler", address, "--no-progress", *tls],
                              capture_output=True, text=True, timeout=300)
    finally:
        for proc in procs[::-1]:
            proc.terminate()
            proc.wait(timeout=30)
    assert done.returncode == 0, done.stderr
    assert len(list((tmp_path / "out" / "cases").glob("*.json"))) == 2
