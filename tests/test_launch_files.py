"""The launch files, without ``ros2 launch`` (launch / launch_ros are not on PyPI).

Each file's ``generate_launch_description`` runs against stand-ins for the launch modules that
take the real constructors' keyword arguments and record them, for every robot and every value
of its arguments that declare ``choices``. What it starts is checked against what exists: each
node is an executable of this package (the console scripts of pyproject.toml here; the installed
``lib/ocra_torch`` in tests/test_colcon_build.py), every parameter it sets is one that node
declares (its settings dataclass in ``nodes/settings.py``) with the right type, every parameter
file exists, every remapping renames a topic the node uses, every launch argument it reads is
declared and every declared one is read. Mutated copies of the real files (a typo in an
executable, a parameter, an argument, a path) must fail the same checks.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import functools
import itertools
import re
import sys
import types
from pathlib import Path
from typing import Callable, Iterator

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "ocra_torch"
LAUNCH_FILES = sorted(p.name for p in (REPO / "launch").glob("*.launch.py"))
DOCS = ("README.md", "docs/ros.md")

# launch.actions.ExecuteProcess's keyword arguments (launch_ros' Node passes the rest on to it).
EXECUTE_PROCESS_KWARGS = {
    "prefix", "cwd", "env", "additional_env", "shell", "sigterm_timeout", "sigkill_timeout", "emulate_tty", "output",
    "output_format", "cached_output", "log_cmd", "on_exit", "respawn", "respawn_delay", "respawn_max_retries", "condition",
}
ROS_ARGUMENT_FLAGS = {"--enclave", "--params-file", "-p", "--param", "-r", "--remap", "--log-level", "-e"}
SPECIAL_REMAPS = {"__node", "__ns", "__name"}


def _scripts() -> dict[str, str]:
    tomllib = pytest.importorskip("tomllib") if sys.version_info < (3, 11) else __import__("tomllib")
    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]


def console_scripts() -> set[str]:
    """The executables this package installs: pyproject.toml's [project.scripts]."""
    return set(_scripts())


def node_executables() -> set[str]:
    """The console scripts that are ROS nodes (entry points in ocra_torch.nodes)."""
    return {name for name, target in _scripts().items() if target.startswith("ocra_torch.nodes.")}


def node_settings(executable: str):
    """The settings dataclass that ``nodes/<executable>.py`` declares its parameters from."""
    from ocra_torch.nodes import settings as S

    source = REPO / "nodes" / f"{executable}.py"
    if not source.is_file():
        return None
    names = {n.id for n in ast.walk(ast.parse(source.read_text())) if isinstance(n, ast.Name)}
    found = [getattr(S, n) for n in sorted(names) if n.endswith("Settings") and dataclasses.is_dataclass(getattr(S, n, None))]
    assert len(found) == 1, f"nodes/{executable}.py uses settings {found}: expected exactly one"
    return found[0]


# ---------------------------------------------------------------------- stand-ins for the launch modules
class LaunchArgumentError(KeyError):
    pass


@dataclasses.dataclass
class Context:
    """Stands in for launch.LaunchContext: the launch arguments' values, and which were read."""

    launch_configurations: dict
    read: set = dataclasses.field(default_factory=set)


def stub_modules(made: list, share_of: Callable[[str], str] | None) -> dict[str, types.ModuleType]:
    """Modules ``launch``, ``launch.actions``, ``launch.substitutions``, ``launch_ros.actions`` (and
    ``ament_index_python.packages`` when ``share_of`` is given; else the real one is used) whose
    classes take the real constructors' arguments; every Node built is appended to ``made``."""

    class LaunchDescription:
        def __init__(self, initial_entities=None, *, deprecated_reason=None):
            self.entities = list(initial_entities or [])

    class DeclareLaunchArgument:
        def __init__(self, name, *, default_value=None, description=None, choices=None, **kwargs):
            if set(kwargs) - {"condition"}:
                raise TypeError(f"DeclareLaunchArgument() got unexpected keyword arguments {sorted(kwargs)}")
            self.name, self.default_value, self.description, self.choices = name, default_value, description, choices

    class OpaqueFunction:
        def __init__(self, *, function, args=None, kwargs=None, **rest):
            if set(rest) - {"condition"}:
                raise TypeError(f"OpaqueFunction() got unexpected keyword arguments {sorted(rest)}")
            self.function, self.args, self.kwargs = function, list(args or []), dict(kwargs or {})

    class LaunchConfiguration:
        def __init__(self, variable_name, *, default=None):
            self.variable_name, self.default = variable_name, default

        def perform(self, context: Context):
            context.read.add(self.variable_name)
            if self.variable_name in context.launch_configurations:
                return context.launch_configurations[self.variable_name]
            if self.default is not None:
                return self.default
            raise LaunchArgumentError(f"launch argument {self.variable_name!r} is read but not declared")

    def Node(*, executable, package=None, name=None, namespace=None, exec_name=None, parameters=None, remappings=None,
             ros_arguments=None, arguments=None, **kwargs):
        unknown = set(kwargs) - EXECUTE_PROCESS_KWARGS
        if unknown:
            raise TypeError(f"Node() got unexpected keyword arguments {sorted(unknown)}")
        node = dict(executable=executable, package=package, name=name, namespace=namespace, parameters=parameters,
                    remappings=remappings, ros_arguments=ros_arguments, arguments=arguments, **kwargs)
        made.append(node)
        return node

    mods = {name: types.ModuleType(name) for name in
            ("launch", "launch.actions", "launch.substitutions", "launch_ros", "launch_ros.actions")}
    mods["launch"].LaunchDescription = LaunchDescription
    mods["launch.actions"].DeclareLaunchArgument = DeclareLaunchArgument
    mods["launch.actions"].OpaqueFunction = OpaqueFunction
    mods["launch.substitutions"].LaunchConfiguration = LaunchConfiguration
    mods["launch_ros.actions"].Node = Node
    if share_of is not None:
        mods["ament_index_python"] = types.ModuleType("ament_index_python")
        mods["ament_index_python.packages"] = types.ModuleType("ament_index_python.packages")
        mods["ament_index_python.packages"].get_package_share_directory = share_of
    return mods


@contextlib.contextmanager
def modules_in_place(mods: dict[str, types.ModuleType]) -> Iterator[None]:
    saved = {name: sys.modules.get(name) for name in mods}
    sys.modules.update(mods)
    try:
        yield
    finally:
        for name, mod in saved.items():
            if mod is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = mod


def repo_share(package: str) -> str:
    """get_package_share_directory for the source tree: the repo has config/ as the share folder does."""
    if package != PACKAGE:
        raise LookupError(f"package {package!r} not found (only {PACKAGE} in this test)")
    return str(REPO)


@dataclasses.dataclass
class LaunchFile:
    """A launch file loaded with the stand-ins: its declared arguments and what each run starts."""

    name: str
    arguments: dict  # name -> DeclareLaunchArgument
    functions: list  # the OpaqueFunctions
    made: list
    mods: dict

    def run(self, overrides: dict | None = None) -> tuple[list[dict], set[str]]:
        """The nodes started with the defaults plus ``overrides``, and the arguments read."""
        values = {name: a.default_value for name, a in self.arguments.items()}
        values.update(overrides or {})
        context = Context(values)
        self.made.clear()
        with modules_in_place(self.mods):
            for f in self.functions:
                f.function(context, *f.args, **f.kwargs)
        return list(self.made), context.read


def load_launch(text: str, name: str, share_of: Callable[[str], str] | None = repo_share) -> LaunchFile:
    made: list = []
    mods = stub_modules(made, share_of)
    ns: dict = {"__name__": name.replace(".", "_"), "__file__": name}
    with modules_in_place(mods):
        exec(compile(text, name, "exec"), ns)
        desc = ns["generate_launch_description"]()
    entities = desc.entities
    arguments = {e.name: e for e in entities if hasattr(e, "default_value")}
    functions = [e for e in entities if hasattr(e, "function")]
    assert len(arguments) + len(functions) == len(entities), f"{name}: entities the checks do not know: {entities}"
    return LaunchFile(name, arguments, functions, made, mods)


# ---------------------------------------------------------------------- the checks
@functools.lru_cache(maxsize=None)
def _parameter_file(path: Path, mtime_ns: int) -> dict:
    data = yaml.safe_load(path.read_text()) or {}
    return {k: v for section in data.values() for k, v in (section or {}).get("ros__parameters", {}).items()}


def node_problems(node: dict, executables: set[str]) -> list[str]:
    """What is wrong with one Node of a launch file (an empty list when nothing is)."""
    exe = node["executable"]
    where = f"node {exe!r}"
    if node["package"] != PACKAGE:
        return [f"{where}: package {node['package']!r}, not {PACKAGE!r}"]
    if exe not in executables:
        return [f"{where}: not an executable of {PACKAGE} (these are: {', '.join(sorted(executables))})"]
    settings = node_settings(exe)
    if settings is None:
        return [f"{where}: no node module nodes/{exe}.py"]
    fields = {f.name: f.default for f in dataclasses.fields(settings)}
    problems, values = [], dict(fields)
    if node.get("output", "log") not in ("screen", "log", "both"):
        problems.append(f"{where}: output {node['output']!r} is not screen, log or both")
    params = node["parameters"] or []
    if not isinstance(params, list):
        return problems + [f"{where}: parameters must be a list of files and dicts, got {type(params).__name__}"]
    for item in params:
        if isinstance(item, (str, Path)):
            path = Path(item)
            if not path.is_file():
                problems.append(f"{where}: parameter file {path}: no such file")
                continue
            for key, value in _parameter_file(path, path.stat().st_mtime_ns).items():
                if key in values:
                    values[key] = value
        elif isinstance(item, dict):
            for key, value in item.items():
                if key not in fields:
                    problems.append(f"{where}: parameter {key!r}: {settings.__name__} does not declare it")
                    continue
                want = type(fields[key])
                if not (type(value) is want or (want is float and type(value) is int)):
                    problems.append(f"{where}: parameter {key!r} = {value!r}: expected {want.__name__}, got {type(value).__name__}")
                values[key] = value
        else:
            problems.append(f"{where}: parameters entry {item!r} is neither a file nor a dict")
    names = {v.lstrip("/") for k, v in values.items() if k.endswith(("_topic", "_action")) and isinstance(v, str) and v}
    for rule in node["remappings"] or []:
        if not (isinstance(rule, tuple) and len(rule) == 2):
            problems.append(f"{where}: remapping {rule!r} is not a (from, to) pair")
            continue
        src = rule[0]
        if src not in SPECIAL_REMAPS and src.lstrip("/") not in names:
            problems.append(f"{where}: remapping from {src!r}: not a topic or action the node uses ({', '.join(sorted(names))})")
    ros_args = node["ros_arguments"] or []
    for i, arg in enumerate(ros_args):
        if arg.startswith("-") and arg not in ROS_ARGUMENT_FLAGS:
            problems.append(f"{where}: ros argument {arg!r} is not a ROS 2 command-line flag")
        if arg == "--enclave" and not (i + 1 < len(ros_args) and ros_args[i + 1].startswith("/")):
            problems.append(f"{where}: --enclave needs an absolute enclave name after it")
    env = node.get("additional_env") or {}
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in env.items()):
        problems.append(f"{where}: additional_env must map str to str: {env!r}")
    return problems


def argument_choices(lf: LaunchFile, keystore: Path | None) -> Iterator[dict]:
    """Every combination of the values of the arguments that declare choices (the others at
    their defaults; ``keystore`` for the SROS2 arguments)."""
    chosen = {n: a.choices for n, a in lf.arguments.items() if a.choices}
    for combo in itertools.product(*chosen.values()):
        values = dict(zip(chosen, combo))
        if values.get("security") == "true" and "keystore" in lf.arguments:
            values["keystore"] = str(keystore)
        yield values


def make_keystore(root: Path, executables: set[str]) -> Path:
    """A folder with an SROS2 enclave folder for every executable (what the hardware launch checks)."""
    for exe in executables:
        (root / "enclaves" / "ocra" / exe).mkdir(parents=True, exist_ok=True)
    return root


def launch_problems(text: str, name: str, executables: set[str], keystore: Path,
                    share_of: Callable[[str], str] | None = repo_share, robots: set[str] | None = None) -> list[str]:
    """Every problem of one launch file's text, over all combinations of its argument choices."""
    try:
        lf = load_launch(text, name, share_of)
    except (TypeError, LaunchArgumentError) as exc:
        return [f"{name}: {exc}"]
    problems, read_any = [], set()
    for arg in lf.arguments.values():
        if arg.choices and arg.default_value not in arg.choices:
            problems.append(f"{name}: argument {arg.name!r}: default {arg.default_value!r} is not one of its choices {arg.choices}")
        if not arg.description:
            problems.append(f"{name}: argument {arg.name!r} has no description")
    if robots is not None and "robot" in lf.arguments and set(lf.arguments["robot"].choices or ()) != robots:
        problems.append(f"{name}: robot choices {lf.arguments['robot'].choices} are not the robots with a config/<robot>.yaml {sorted(robots)}")
    combos = 0
    for values in argument_choices(lf, keystore):
        combos += 1
        try:
            nodes, read = lf.run(values)
        except (TypeError, LaunchArgumentError) as exc:
            problems.append(f"{name} {values}: {exc}")
            continue
        read_any |= read
        if not nodes:
            problems.append(f"{name} {values}: starts no node")
        for node in nodes:
            problems += [f"{name} {values}: {p}" for p in node_problems(node, executables)]
    for unread in sorted(set(lf.arguments) - read_any):
        problems.append(f"{name}: argument {unread!r} is declared but never read")
    return sorted(set(problems)) if combos else [f"{name}: no combination of arguments ran"]


def documented_launches() -> list[tuple[str, str, dict]]:
    """Every ``ros2 launch ocra_torch FILE a:=b ...`` line of the docs and the launch files' docstrings."""
    found = []
    pattern = re.compile(rf"ros2 launch {PACKAGE} (\S+)((?: +[\w]+:=\S+)*)")
    for rel in (*DOCS, *(f"launch/{n}" for n in LAUNCH_FILES)):
        for m in pattern.finditer((REPO / rel).read_text()):
            found.append((rel, m.group(1), dict(a.split(":=", 1) for a in m.group(2).split())))
    return found


# ---------------------------------------------------------------------- tests
@pytest.fixture(scope="module")
def keystore(tmp_path_factory):
    return make_keystore(tmp_path_factory.mktemp("keystore"), console_scripts())


def robots_with_config() -> set[str]:
    return {p.name.removesuffix(".yaml") for p in (REPO / "config").glob("*.yaml")}


@pytest.mark.parametrize("launch_file", LAUNCH_FILES)
def test_launch_file_starts_existing_executables_with_declared_parameters(launch_file, keystore, monkeypatch):
    monkeypatch.delenv("ROS_SECURITY_KEYSTORE", raising=False)
    text = (REPO / "launch" / launch_file).read_text()
    assert launch_problems(text, launch_file, console_scripts(), keystore, robots=robots_with_config()) == []
    lf = load_launch(text, launch_file)
    for robot in robots_with_config():  # every node reads the robot's own parameter file first
        for node in lf.run({"robot": robot})[0]:
            assert Path(node["parameters"][0]) == REPO / "config" / f"{robot}.yaml"


def test_the_launch_files_start_every_node_between_them(keystore):
    started = set()
    for name in LAUNCH_FILES:
        lf = load_launch((REPO / "launch" / name).read_text(), name)
        for values in argument_choices(lf, keystore):
            started |= {n["executable"] for n in lf.run(values)[0]}
    assert started == node_executables(), "a node no launch file starts, or a launch file starting something else"


def test_documented_launch_commands_use_declared_arguments():
    docs = documented_launches()
    assert {f for _, f, _ in docs} == set(LAUNCH_FILES), docs
    for rel, name, values in docs:
        assert name in LAUNCH_FILES, f"{rel}: ros2 launch {name}: no such launch file"
        lf = load_launch((REPO / "launch" / name).read_text(), name)
        for arg, value in values.items():
            assert arg in lf.arguments, f"{rel}: {name} has no argument {arg!r} (declared: {sorted(lf.arguments)})"
            choices = lf.arguments[arg].choices
            assert not choices or value in choices, f"{rel}: {name} {arg}:={value} is not one of {choices}"


# Mutations of the real files, and the problem each must produce (None: the mutation is valid).
MUTATIONS = {
    "executable typo": ("sim.launch.py", 'executable="ocra_sim_node"', 'executable="ocra_sim_nod"', "not an executable of ocra_torch"),
    "parameter typo": ("camera.launch.py", '{"source": arg("source"),', '{"sorce": arg("source"),', "'sorce': TrackerSettings does not declare it"),
    "parameter type": ("camera.launch.py", '"preview": arg("preview") == "true"', '"preview": arg("preview")', "expected bool, got str"),
    "argument typo": ("sim.launch.py", '"mode": arg("mode")', '"mode": arg("mdoe")', "'mdoe' is read but not declared"),
    "argument unused": ("sim.launch.py", '"file": arg("file")', '"file": ""', "'file' is declared but never read"),
    "missing parameter file": ("hardware.launch.py", '/ "config" /', '/ "configs" /', "no such file"),
    "Node keyword typo": ("camera.launch.py", 'output="screen"', 'ouput="screen"', "unexpected keyword arguments ['ouput']"),
    "remapping an unused topic": ("sim.launch.py", 'executable="ocra_sim_node", ', 'executable="ocra_sim_node", remappings=[("/human/skeleton", "/arm")], ',
                                  "remapping from '/human/skeleton': not a topic"),
    "remapping a used topic": ("sim.launch.py", 'executable="ocra_sim_node", ', 'executable="ocra_sim_node", remappings=[("/human/skeletal_data", "/arm")], ', None),
    # on every node of the hardware launch: ocra_node uses that action, camera_tracker does not
    "remapping an action": ("hardware.launch.py", 'output="screen", ', 'output="screen", remappings=[("/joint_impedance_controller/follow_joint_trajectory", "/arm/fjt")], ',
                            "node 'camera_tracker': remapping from '/joint_impedance_controller/follow_joint_trajectory': not a topic"),
    "default not a choice": ("sim.launch.py", 'default_value="arc"', 'default_value="circle"', "default 'circle' is not one of its choices"),
    "a robot without config": ("sim.launch.py", '"rx200", "panda", "ur5", "so101"]', '"rx200", "panda", "ur5", "so101", "ur10"]', "no such file"),
}


@pytest.mark.parametrize("case", sorted(MUTATIONS))
def test_a_mutated_launch_file_fails_the_checks(case, keystore, monkeypatch):
    monkeypatch.delenv("ROS_SECURITY_KEYSTORE", raising=False)
    name, old, new, expected = MUTATIONS[case]
    text = (REPO / "launch" / name).read_text()
    assert text.count(old) >= 1, f"the mutation {case!r} no longer applies to {name}: {old!r} is not in it"
    problems = launch_problems(text.replace(old, new, 1), name, console_scripts(), keystore)
    if expected is None:
        assert problems == []
    else:
        assert any(expected in p for p in problems), problems


# ---------------------------------------------------------------------- the hardware launch's SROS2 arguments
def _hardware(monkeypatch):
    monkeypatch.delenv("ROS_SECURITY_KEYSTORE", raising=False)
    return load_launch((REPO / "launch" / "hardware.launch.py").read_text(), "hardware.launch.py")


def test_hardware_launch_runs_every_node_in_its_sros2_enclave(monkeypatch, tmp_path):
    lf = _hardware(monkeypatch)
    assert lf.arguments["security"].default_value == "false" and lf.arguments["keystore"].default_value == ""
    made, _ = lf.run()  # security off by default: no enclave, no security environment
    assert made and all(not n["ros_arguments"] and "additional_env" not in n for n in made)
    make_keystore(tmp_path / "ks", {"camera_tracker", "ocra_node", "visualizer"})
    made, _ = lf.run({"security": "true", "keystore": str(tmp_path / "ks")})
    assert {n["executable"] for n in made} == {"camera_tracker", "ocra_node", "visualizer"}
    for n in made:
        assert n["ros_arguments"] == ["--enclave", f"/ocra/{n['executable']}"]
        assert n["additional_env"] == {"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Enforce",
                                       "ROS_SECURITY_KEYSTORE": str((tmp_path / "ks").resolve())}
    monkeypatch.setenv("ROS_SECURITY_KEYSTORE", str(tmp_path / "ks"))  # the keystore from the environment
    made, _ = lf.run({"security": "true", "viz": "false"})
    assert [n["executable"] for n in made] == ["camera_tracker", "ocra_node"] and all("--enclave" in n["ros_arguments"] for n in made)


def test_hardware_launch_security_errors_name_the_fix(monkeypatch, tmp_path):
    lf = _hardware(monkeypatch)
    with pytest.raises(ValueError, match="needs keystore:=DIR"):
        lf.run({"security": "true"})
    (tmp_path / "enclaves" / "ocra" / "ocra_node").mkdir(parents=True)
    with pytest.raises(ValueError, match=r"no enclave /ocra/camera_tracker, /ocra/visualizer; create each with `ros2 security create_enclave"):
        lf.run({"security": "true", "keystore": str(tmp_path)})
    with pytest.raises(ValueError, match="security must be true or false"):
        lf.run({"security": "yes"})  # `ros2 launch` refuses it first (choices); the function does too
    assert lf.made == []
