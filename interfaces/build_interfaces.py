"""Build the interface packages under interfaces/ (tf2_msgs, grasp_cell_interfaces) with colcon from the ROS 2
pip wheels.

The pip wheels ship rclpy and the common message packages but no tf2_msgs, and grasp_cell_interfaces (the
policy's service and the typed outcome) is the project's own; the wheels do ship ament_cmake, rosidl and the
typesupport generators, so the packages are built the ROS way, once, by `make`:

    .venv/bin/python interfaces/build_interfaces.py            # installs into the venv itself

By default it installs into the venv's own prefix, beside the wheels' message packages
(lib/libtf2_msgs__*.so, lib/python3.X/site-packages/tf2_msgs, share/tf2_msgs, the same for
grasp_cell_interfaces), where the wheels' loader already looks: console scripts and node subprocesses need
nothing sourced.
`--install-base DIR` installs elsewhere (tests build into a temporary directory).

Where a package is importable already from elsewhere (tf2_msgs on a full ROS install, or a workspace's
grasp_cell_interfaces), it is not built: that one is used. Each built package's type hashes are printed
(msgs_doc/interfaces.md lists them).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PACKAGES = ("tf2_msgs", "grasp_cell_interfaces")
# Each package's check: the modules to import and the interfaces (msg/Name, srv/Name, action/Name) whose type hashes
# are printed.
CHECKS = {
    "tf2_msgs": (("tf2_msgs.msg",), ("msg/TFMessage",)),
    "grasp_cell_interfaces": (("grasp_cell_interfaces.msg", "grasp_cell_interfaces.srv"),
                              ("msg/ActionCandidate", "msg/ActionOutcome", "srv/GetActionCandidates")),
}


def python_site_packages(prefix: Path) -> Path:
    return prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"


def runtime_environment(install_base: Path, base: dict | None = None) -> dict:
    """The environment under which an install outside the venv's prefix is importable."""
    env = dict(os.environ if base is None else base)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(python_site_packages(install_base)), env.get("PYTHONPATH")]))
    env["LD_LIBRARY_PATH"] = os.pathsep.join(filter(None, [str(install_base / "lib"), env.get("LD_LIBRARY_PATH")]))
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(filter(None, [str(install_base), env.get("AMENT_PREFIX_PATH")]))
    return env


def importable_elsewhere(module: str, install_base: Path) -> str | None:
    """The file of `module` if this interpreter imports it from outside install_base, else None."""
    probe = subprocess.run([sys.executable, "-c", f"import {module} as m; print(m.__file__)"],
                           capture_output=True, text=True, timeout=120)
    if probe.returncode != 0:
        return None
    location = probe.stdout.strip().splitlines()[-1]
    try:
        Path(location).resolve().relative_to(install_base.resolve())
        return None
    except ValueError:
        return location


def numpy_include() -> str:
    import numpy

    return numpy.get_include()


def missing_tools() -> list[str]:
    return [tool for tool in ("cmake", "cc", "c++") if shutil.which(tool) is None]


def forget_foreign_builds(packages: list[str], build_base: Path) -> list[str]:
    """Remove the build folders that CMake configured from another checkout's sources (CMake refuses to reuse
    them: "does not match the source used to generate cache"); the packages whose folder went."""
    removed = []
    for package in packages:
        cache = build_base / "build" / package / "CMakeCache.txt"
        if not cache.is_file():
            continue
        home = next((line.split("=", 1)[1] for line in cache.read_text(errors="replace").splitlines()
                     if line.startswith("CMAKE_HOME_DIRECTORY:")), "")
        if home and Path(home).resolve() != (HERE / package).resolve():
            shutil.rmtree(cache.parent)
            removed.append(package)
    return removed


def build(packages: list[str], prefix: Path, install_base: Path, build_base: Path, log_file: Path) -> int:
    colcon = Path(sys.executable).with_name("colcon")
    if not colcon.exists():
        colcon = Path(shutil.which("colcon") or "colcon")
    env = dict(os.environ)
    bin_dir = str(Path(sys.executable).parent)
    env["PATH"] = os.pathsep.join([bin_dir, env.get("PATH", "")])
    # ament's resource index (which typesupports exist) and find_package both look in the wheels' prefix.
    for variable in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        env[variable] = os.pathsep.join(filter(None, [str(prefix), env.get(variable)]))
    command = [
        str(colcon), "--log-base", str(build_base / "log"), "build",
        "--base-paths", str(HERE), "--packages-select", *packages,
        "--build-base", str(build_base / "build"), "--install-base", str(install_base), "--merge-install",
        "--event-handlers", "console_direct+",
        "--cmake-args", "-DBUILD_TESTING=OFF", "-DCMAKE_BUILD_TYPE=Release",
        f"-DPython3_EXECUTABLE={sys.executable}",
        f"-DCMAKE_PROJECT_INCLUDE={HERE / 'wheel_targets.cmake'}",
        f"-DWHEEL_PYTHON_INCLUDE_DIR={sysconfig.get_paths()['include']}",
        f"-DWHEEL_NUMPY_INCLUDE_DIR={numpy_include()}",
    ]
    log_file.parent.mkdir(parents=True, exist_ok=True)
    with open(log_file, "w") as log:
        log.write(" ".join(command) + "\n")
        log.flush()
        return subprocess.run(command, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=build_base).returncode


def type_hashes(install_base: Path, package: str, interfaces) -> dict:
    """{"package/kind/Name": its RIHS01 hash} from the type descriptions rosidl installs (share/package/kind/Name.json;
    a service's file describes its request, response and event too, under their own names)."""
    hashes = {}
    for interface in interfaces:
        description = json.loads((install_base / "share" / package / f"{interface}.json").read_text())
        name = f"{package}/{interface}"
        hashes[name] = next(h["hash_string"] for h in description["type_hashes"] if h["type_name"] == name)
    return hashes


def check_import(modules, install_base: Path, prefix: Path) -> subprocess.CompletedProcess:
    env = None if install_base.resolve() == prefix.resolve() else runtime_environment(install_base)
    return subprocess.run([sys.executable, "-c", f"import {', '.join(modules)}"], env=env, capture_output=True,
                          text=True, timeout=120)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--prefix", type=Path, default=Path(sys.prefix),
                        help="prefix holding the ROS 2 wheels (default: this interpreter's venv)")
    parser.add_argument("--install-base", type=Path, default=None, help="where to install (default: --prefix)")
    parser.add_argument("--build-base", type=Path, default=None,
                        help="colcon's build and log folders (default: PREFIX/interfaces-build)")
    parser.add_argument("--force", action="store_true", help="build even where the package is importable already")
    args = parser.parse_args(argv)
    prefix = args.prefix.resolve()
    install_base = (args.install_base or prefix).resolve()
    build_base = (args.build_base or prefix / "interfaces-build").resolve()

    wanted = []
    for package in PACKAGES:
        module = CHECKS[package][0][-1]
        found = None if args.force else importable_elsewhere(module, install_base)
        if found:
            print(f"{package}: using the installed one at {found}")
        else:
            wanted.append(package)
    if not wanted:
        return 0
    missing = missing_tools()
    if missing:
        print(f"cannot build {', '.join(wanted)}: {', '.join(missing)} not found on PATH "
              "(apt-get install cmake g++)", file=sys.stderr)
        return 1
    build_base.mkdir(parents=True, exist_ok=True)
    for package in forget_foreign_builds(wanted, build_base):
        print(f"{package}: its build folder was configured from another checkout; building it afresh")
    log_file = build_base / "build.log"
    started = time.monotonic()
    print(f"building {', '.join(wanted)} with colcon into {install_base} (log: {log_file})", flush=True)
    if build(wanted, prefix, install_base, build_base, log_file) != 0:
        tail = log_file.read_text(errors="replace").splitlines()[-40:]
        print("\n".join(tail), file=sys.stderr)
        print(f"building {', '.join(wanted)} failed; the whole log is in {log_file}", file=sys.stderr)
        return 1
    for package in wanted:
        modules, interfaces = CHECKS[package]
        imported = check_import(modules, install_base, prefix)
        if imported.returncode != 0:
            print(imported.stderr[-3000:], file=sys.stderr)
            print(f"{package} was built but `import {', '.join(modules)}` fails", file=sys.stderr)
            return 1
        for name, type_hash in type_hashes(install_base, package, interfaces).items():
            print(f"{name}: {type_hash}")
    print(f"built {', '.join(wanted)} in {time.monotonic() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
