"""SROS2: a control node started with ROS_SECURITY_ENABLE=true and ROS_SECURITY_STRATEGY=Enforce
never comes up on open DDS.

Run inside a loopback-only network namespace, the installed ``ocra_sim_node`` is started
with ``--enclave /ocra/ocra_sim_node`` as hardware.launch.py starts its nodes:
- the keystore lacks the enclave: the node refuses to start, with a one-line error;
- the keystore has the enclave folder: rcl resolves it (``Found security directory``) and
  the node comes up only when Fast DDS accepts the credentials. The Fast DDS of the PyPI ROS
  wheels is built without the security plugins, so here it refuses every secured participant
  ("This Fast DDS version doesn't have the security libraries"): the node must exit, not
  fall back. A full secured run (a keystore from ``ros2 security``) needs ROS 2 from the
  ROS apt repositories and is not exercised here (docs/ros.md, Security).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_nodes_harness import REPO, in_netns, require_ros, ros_env, venv_script  # noqa: E402

ENCLAVE = "/ocra/ocra_sim_node"


def run_secured(keystore: Path, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    require_ros()
    env = ros_env()
    env.update(ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY="Enforce", ROS_SECURITY_KEYSTORE=str(keystore))
    argv = [venv_script("ocra_sim_node"), "--ros-args", "--params-file", str(REPO / "config" / "rx200.yaml"),
            "--enclave", ENCLAVE]
    try:
        return subprocess.run(in_netns(argv), env=env, capture_output=True, text=True, timeout=timeout_s, cwd=REPO)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"ocra_sim_node with Enforce kept running for {timeout_s} s (it started without its credentials?):\n"
                    f"{(exc.stderr or b'')[-3000:]}")


def test_enforce_without_the_enclave_does_not_start(tmp_path):
    (tmp_path / "enclaves" / "ocra" / "another_node").mkdir(parents=True)
    r = run_secured(tmp_path)
    out = r.stdout + r.stderr
    assert r.returncode == 2, out[-3000:]
    assert "OcraSimNode: error: cannot create the node:" in out and "ROS_SECURITY_ENABLE=true" in out, out[-3000:]
    assert "Traceback" not in out and "solver warmed up" not in out


def test_enforce_with_the_enclave_resolves_it_and_never_runs_open(tmp_path):
    enclave_dir = tmp_path / "enclaves" / "ocra" / "ocra_sim_node"
    enclave_dir.mkdir(parents=True)
    r = run_secured(tmp_path)
    out = r.stdout + r.stderr
    assert f"Found security directory: {enclave_dir}" in out, out[-3000:]
    # no valid credentials here (and, with the PyPI wheels, no security plugins): it must not run
    assert r.returncode == 2 and "cannot create the node" in out and "Traceback" not in out, out[-3000:]
    if "doesn't have the security libraries" in out:
        print("\nthis Fast DDS has no security plugins: a secured node cannot run here (it refuses, as it must)")
