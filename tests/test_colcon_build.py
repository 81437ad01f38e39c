"""``colcon build`` of this package the way ROS users build it, in a temporary workspace.

The working tree's files (tracked and untracked, not ignored: what a fresh clone plus the work
in progress has) are copied to ``WS/src/ocra_torch``; the project's colcon (the ``ros2-test``
extra: colcon-core, colcon-ros, colcon-python-setup-py) builds it with

    colcon --log-base LOG build --base-paths WS/src --build-base BUILD --install-base INSTALL

inside a loopback-only network namespace (the build needs no network). The install tree must
hold what ``ros2 run`` / ``ros2 launch`` look for: the ament index marker, package.xml, the
launch files, the parameter files, one executable per console script under lib/ocra_torch, the
package (and the native kernel) imported from the install after ``. INSTALL/setup.sh``; every
installed executable starts from there (the nodes for a second in the namespace, then
SIGTERM: a clean exit; ``ocra --help``), and the installed launch files, read with the real
ament_index_python, find the installed parameter files and executables.

Driver (in the namespace): starts every installed executable with the install's environment and
records how each started and stopped.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_launch_files import LAUNCH_FILES, console_scripts, launch_problems, load_launch, make_keystore, node_executables  # noqa: E402
from test_nodes_harness import _netns_problem, in_netns, run_driver  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "ocra_torch"
COLCON = Path(sys.executable).parent / "colcon"
# not part of a source tree: the environment, and colcon's own output folders
NOT_SOURCE = {".venv", "build", "install", "log"}
# what colcon's setup would have set by an earlier workspace: the build starts without them
UNDERLAY_VARS = ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "CMAKE_PREFIX_PATH", "PYTHONPATH", "COLCON_CURRENT_PREFIX")
READY_TIMEOUT_S = 180.0  # a node's start (torch import, robot model, warm-up) on a loaded 2-core machine
RUN_S = 1.0  # how long each node runs once started


def colcon_problem() -> str | None:
    if importlib.util.find_spec("colcon_core") is None or not COLCON.exists():
        return f"colcon is not installed beside {sys.executable}: pip install -e '.[ros2-test]' (scripts/dev.sh test does it)"
    return None


def source_files() -> list[str]:
    """The working tree's files as a clone with the work in progress has them: tracked and
    untracked, not ignored, still present."""
    try:
        out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, capture_output=True,
                             check=True).stdout.decode()
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"cannot list the source files with git ({exc}): this test copies a git checkout")
    files = [f for f in out.split("\0") if f and f.split("/")[0] not in NOT_SOURCE and (REPO / f).is_file()]
    # a virtual environment that .gitignore does not name (its folder holds pyvenv.cfg) is not source either
    venvs = tuple(f.removesuffix("pyvenv.cfg") for f in files if f.endswith("/pyvenv.cfg"))
    return sorted(f for f in files if not f.startswith(venvs))


def clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in UNDERLAY_VARS}
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    return env


def sourced_env(install_base: Path, env: dict[str, str]) -> dict[str, str]:
    """``env`` after ``. INSTALL/setup.sh`` (the sh script colcon-core writes; a ROS machine's
    colcon-bash writes setup.bash beside it)."""
    out = subprocess.run(["sh", "-c", '. "$1/setup.sh" && env -0', "sh", str(install_base)], env=env, capture_output=True,
                         check=True).stdout.decode()
    return dict(item.split("=", 1) for item in out.split("\0") if "=" in item)


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    problem = colcon_problem()
    if problem:
        pytest.skip(problem)
    root = tmp_path_factory.mktemp("colcon")
    src = root / "ws" / "src" / PACKAGE
    files = source_files()
    for rel in files:
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, src / rel)
    argv = [str(COLCON), "--log-base", str(root / "log"), "build", "--base-paths", str(root / "ws" / "src"),
            "--build-base", str(root / "build"), "--install-base", str(root / "install")]
    netns = _netns_problem() is None
    t0 = time.monotonic()
    r = subprocess.run(in_netns(argv) if netns else argv, cwd=root / "ws", env=clean_env(), capture_output=True, text=True,
                       timeout=600)
    build_s = time.monotonic() - t0
    out = r.stdout + r.stderr
    assert r.returncode == 0, f"colcon build failed (exit {r.returncode}):\n{out[-6000:]}"
    print(f"\ncolcon build: {len(files)} files, {build_s:.1f} s ({'loopback-only namespace' if netns else 'with network'})")
    install_base = root / "install"
    return {"root": root, "src": src, "out": out, "install_base": install_base, "prefix": install_base / PACKAGE,
            "env": sourced_env(install_base, clean_env())}


def package_xml_exec_depends() -> set[str]:
    return {e.text for e in ET.parse(REPO / "package.xml").getroot().iter("exec_depend")}


def test_colcon_builds_the_package_as_ament_python(ws):
    assert f"Finished <<< {PACKAGE}" in ws["out"], ws["out"][-3000:]
    prefix = ws["prefix"]
    # colcon-ros gave it the ament hooks: identified from package.xml as a ROS package, not plain Python
    assert (prefix / "share" / PACKAGE / "hook" / "ament_prefix_path.dsv").is_file()
    deps = (prefix / "share" / "colcon-core" / "packages" / PACKAGE).read_text().split(":")
    assert set(deps) == package_xml_exec_depends()
    # the source tree is left as it was (colcon builds out of tree)
    assert not list(ws["src"].glob("*.egg-info")) and not (ws["src"] / "build").exists()


def test_install_tree_has_the_ament_marker_package_xml_launch_and_parameter_files(ws):
    prefix = ws["prefix"]
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE
    assert marker.is_file(), "the ament index marker (ros2 run / ros2 launch / get_package_share_directory find the package by it)"
    share = prefix / "share" / PACKAGE
    assert (share / "package.xml").read_bytes() == (REPO / "package.xml").read_bytes()
    for folder, pattern in (("launch", "*.launch.py"), ("config", "*.yaml")):
        want = {p.name: p.read_bytes() for p in (REPO / folder).glob(pattern)}
        got = {p.name: p.read_bytes() for p in (share / folder).glob(pattern)}
        assert want and got == want, f"share/{PACKAGE}/{folder}: {sorted(got)} against the source's {sorted(want)}"


def test_one_executable_per_console_script_under_lib(ws):
    lib = ws["prefix"] / "lib" / PACKAGE
    scripts = console_scripts()
    assert {p.name for p in lib.iterdir()} == scripts
    nodes = node_executables()
    assert nodes == {"camera_tracker", "ocra_node", "ocra_sim_node", "fake_skeleton_pub", "visualizer"}  # docs/ros.md's table
    assert all((REPO / "nodes" / f"{name}.py").is_file() for name in nodes)
    for name in scripts:
        path = lib / name
        assert os.access(path, os.X_OK), f"{path} is not executable"
        assert path.read_text().splitlines()[0] == f"#!{sys.executable}", "the script runs the Python that colcon built with"
    # the installed distribution's entry points are pyproject's
    import importlib.metadata

    (dist,) = importlib.metadata.distributions(path=[str(p) for p in (ws["prefix"] / "lib").glob("python3*/site-packages")])
    assert {ep.name for ep in dist.entry_points if ep.group == "console_scripts"} == scripts


def test_the_install_is_what_python_imports_after_sourcing_setup(ws):
    code = ("import json, ocra_torch, ocra_torch.nodes.ocra_sim_node as n, ocra_torch.native as k\n"
            "print(json.dumps({'pkg': ocra_torch.__file__, 'node': n.__file__, 'kernel': k.kernel_path(), 'error': k.error()}))")
    r = subprocess.run([sys.executable, "-c", code], env=ws["env"], capture_output=True, text=True, cwd=ws["root"], timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    prefix = str(ws["prefix"])
    assert ws["env"]["AMENT_PREFIX_PATH"].split(":")[0] == prefix
    assert got["pkg"].startswith(prefix) and got["node"].startswith(prefix), got
    built = list((ws["prefix"] / "lib").glob("python3*/site-packages/ocra_torch/native/_kernel*.so"))
    if shutil.which("cc") or shutil.which("gcc"):
        assert built, "a C compiler is here, but colcon's build_ext did not build the native kernel"
    if built:
        assert got["error"] is None and got["kernel"] is not None and got["kernel"].startswith(prefix), got
    else:
        assert got["error"], "no kernel built, and native.error() does not say why"


def test_installed_launch_files_find_the_installed_executables_and_parameter_files(ws, monkeypatch, tmp_path):
    ament = pytest.importorskip("ament_index_python.packages", reason="ament_index_python comes with the ros2 extra")
    monkeypatch.setenv("AMENT_PREFIX_PATH", ws["env"]["AMENT_PREFIX_PATH"])
    monkeypatch.delenv("ROS_SECURITY_KEYSTORE", raising=False)
    share = Path(ament.get_package_share_directory(PACKAGE))
    assert share == ws["prefix"] / "share" / PACKAGE
    executables = {p.name for p in (ws["prefix"] / "lib" / PACKAGE).iterdir()}
    keystore = make_keystore(tmp_path / "keystore", executables)
    for name in LAUNCH_FILES:
        text = (share / "launch" / name).read_text()
        assert launch_problems(text, name, executables, keystore, share_of=None) == []
        for node in load_launch(text, name, share_of=None).run()[0]:  # the real ament index: the install's files
            assert Path(node["parameters"][0]).parent == share / "config"


# ---------------------------------------------------------------------- every installed executable starts
# name -> (arguments, log line that shows it is up, or None: it runs to its end)
def start_plan(config: Path, work: Path, control_msgs: bool = True) -> dict[str, tuple[list[str], str | None]]:
    ros = ["--ros-args", "--params-file", str(config)]
    return {
        "ocra": (["--help"], None),
        "ocra_sim_node": (ros, "solver warmed up"),
        # without control_msgs the node warms up, then says what is missing and exits 2: run it to its end
        "ocra_node": (ros, "solver warmed up" if control_msgs else None),
        "fake_skeleton_pub": (ros + ["-p", "mode:=arc"], "publishing arc"),
        "visualizer": (ros + ["-p", "viewer:=save", "-p", f"rrd_path:={work / 'viz.rrd'}"], "visualising"),
        "camera_tracker": (ros + ["-p", f"source:={work / 'blank.png'}", "-p", "require_calibration:=false"], "tracking the right arm"),
    }


def write_png(path: Path, width: int, height: int) -> None:
    """A black RGB image (the camera_tracker's frame source; no arm in it)."""
    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    raw = b"".join(b"\0" + bytes(3 * width) for _ in range(height))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def driver(out_path: str, install_base: str) -> None:
    install_base = Path(install_base)
    prefix = install_base / PACKAGE
    work = Path(out_path).parent
    write_png(work / "blank.png", 64, 48)
    env = sourced_env(install_base, {k: v for k, v in os.environ.items() if k not in UNDERLAY_VARS})
    plan = start_plan(prefix / "share" / PACKAGE / "config" / "rx200.yaml", work, importlib.util.find_spec("control_msgs") is not None)
    rec, procs = {}, {}
    for path in sorted((prefix / "lib" / PACKAGE).iterdir()):
        if path.name not in plan:
            rec[path.name] = {"error": "no start check for this executable"}
            continue
        log = open(work / f"{path.name}.log", "w")
        procs[path.name] = (subprocess.Popen([str(path), *plan[path.name][0]], env=env, stdout=log, stderr=subprocess.STDOUT,
                                             cwd=work), log, time.monotonic())
    pending = dict(procs)
    while pending:  # each node: wait until it is up (or has ended), let it run RUN_S, then SIGTERM
        for name, (proc, log, t0) in list(pending.items()):
            ready = plan[name][1]
            text = (work / f"{name}.log").read_text(errors="replace")
            up = ready is not None and ready in text
            if proc.poll() is not None or up or time.monotonic() - t0 > READY_TIMEOUT_S:
                entry = rec[name] = {"up_s": time.monotonic() - t0 if up else None}
                if proc.poll() is None:
                    time.sleep(RUN_S)
                    entry["running_after_s"] = proc.poll() is None
                    proc.send_signal(signal.SIGTERM)
                    t_sig = time.monotonic()
                    try:
                        proc.wait(30.0)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                        proc.wait()
                    entry["stop_s"] = time.monotonic() - t_sig
                    entry["signalled"] = True
                entry["code"] = proc.returncode
                log.close()
                entry["log"] = (work / f"{name}.log").read_text(errors="replace")[-4000:]
                del pending[name]
        time.sleep(0.2)
    rec["_env"] = {k: env.get(k, "") for k in ("AMENT_PREFIX_PATH", "PYTHONPATH")}
    rec["_control_msgs"] = importlib.util.find_spec("control_msgs") is not None
    rec["_mediapipe"] = importlib.util.find_spec("mediapipe") is not None
    Path(out_path).write_text(json.dumps(rec))


@pytest.fixture(scope="module")
def starts(ws, tmp_path_factory):
    return run_driver(__file__, tmp_path_factory.mktemp("colcon_run") / "starts.json", str(ws["install_base"]), timeout_s=400)


def test_every_installed_executable_starts(ws, starts):
    names = {p.name for p in (ws["prefix"] / "lib" / PACKAGE).iterdir()}
    assert names <= set(starts), starts.keys()
    assert starts["_env"]["AMENT_PREFIX_PATH"].split(":")[0] == str(ws["prefix"])
    for name in sorted(names):
        r = starts[name]
        assert "error" not in r, f"{name}: {r['error']} (add it to start_plan)"
        summary = f"{name}: {json.dumps({k: v for k, v in r.items() if k != 'log'})}\n{r['log']}"
        if name == "ocra":
            assert r["code"] == 0 and "usage: ocra" in r["log"], summary
            continue
        if name == "ocra_node" and not starts["_control_msgs"]:
            # a pip-only install has no control_msgs: the node says so and exits 2 (docs/ros.md)
            assert r["code"] == 2 and "control_msgs" in r["log"] and "Traceback" not in r["log"], summary
            continue
        if name == "camera_tracker" and not starts["_mediapipe"]:
            assert r["code"] == 2 and ": error:" in r["log"] and "Traceback" not in r["log"], summary
            continue
        assert r["up_s"] is not None, f"{name} did not start (no {start_plan(Path(), Path())[name][1]!r} in its log)\n{summary}"
        assert r.get("signalled") and r["running_after_s"], f"{name} ended by itself\n{summary}"
        assert r["code"] == 0 and "Traceback" not in r["log"], f"{name} did not stop cleanly on SIGTERM\n{summary}"
    print("\n" + ", ".join(f"{n} up in {starts[n]['up_s']:.1f} s" for n in sorted(names) if starts[n].get("up_s")))


if __name__ == "__main__" and "--driver" in sys.argv:
    i = sys.argv.index("--driver")
    driver(sys.argv[i + 1], sys.argv[i + 2])
