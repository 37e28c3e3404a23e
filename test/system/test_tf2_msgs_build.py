"""The interface packages for pip installs: `make` builds them with colcon from the wheels (interfaces/). tf2_msgs
is the upstream type: same name, same fields, same type hash, the same bytes on the wire. grasp_cell_interfaces
(the policy's service and the typed outcome) builds with its msg and srv type hashes as msgs_doc/interfaces.md
lists them."""

import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "interfaces"))
from build_interfaces import HERE, forget_foreign_builds, runtime_environment  # noqa: E402

from cell_contract.processes import stop_process_group  # noqa: E402

# the fresh build compiles both packages' typesupports (about 2 minutes on 2 idle cores; far more beside other work)
pytestmark = pytest.mark.timeout(1200)

# tf2_msgs/msg/TFMessage's type hash on ROS 2 Jazzy, as its /tf publishers announce it.
JAZZY_TFMESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"

PUBLISHER = textwrap.dedent("""
    import time
    import rclpy
    import tf2_msgs.msg
    from geometry_msgs.msg import TransformStamped
    from cell_contract.qos import latched_qos
    print(tf2_msgs.msg.__file__, flush=True)
    rclpy.init()
    node = rclpy.create_node("fresh_tf2_msgs_publisher")
    publisher = node.create_publisher(tf2_msgs.msg.TFMessage, "tf_static", latched_qos())
    t = TransformStamped()
    t.header.frame_id, t.child_frame_id = "world", "fresh_frame"
    t.header.stamp.sec, t.header.stamp.nanosec = 12, 345
    t.transform.translation.x, t.transform.rotation.z, t.transform.rotation.w = 0.25, 0.6, 0.8
    publisher.publish(tf2_msgs.msg.TFMessage(transforms=[t]))
    deadline = time.monotonic() + 60  # the test stops it sooner
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
""")


def indexed_interfaces(install: Path, package: str) -> tuple[str, str]:
    """The ament index's `rosidl_interfaces` entry of `package` (its interface files, its prefix) with `install` as
    the only prefix, as `ros2 interface` finds it there."""
    from ament_index_python import get_resource

    old = os.environ.get("AMENT_PREFIX_PATH")
    os.environ["AMENT_PREFIX_PATH"] = str(install)
    try:
        return get_resource("rosidl_interfaces", package)
    finally:
        os.environ.pop("AMENT_PREFIX_PATH") if old is None else os.environ.__setitem__("AMENT_PREFIX_PATH", old)


def test_the_venv_imports_tf2_msgs_without_any_environment():
    """As a console script or a node subprocess would: nothing sourced, nothing exported."""
    env = {key: value for key, value in os.environ.items()
           if key not in ("PYTHONPATH", "LD_LIBRARY_PATH", "AMENT_PREFIX_PATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE")}
    script = "import tf2_msgs.msg, rclpy.serialization as s; print(len(s.serialize_message(tf2_msgs.msg.TFMessage())))"
    result = subprocess.run([sys.executable, "-c", script], env=env, cwd="/", capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().splitlines()[-1] == "8"  # CDR header + an empty sequence


def test_the_definition_is_upstreams():
    from rosbags.typesys import Stores, get_typestore

    definition = (REPO / "interfaces" / "tf2_msgs" / "msg" / "TFMessage.msg").read_text().split()
    assert definition == ["geometry_msgs/TransformStamped[]", "transforms"]
    # rosbags carries its own copy of the Jazzy definitions and computes the hash independently
    assert get_typestore(Stores.ROS2_JAZZY).hash_rihs01("tf2_msgs/msg/TFMessage") == JAZZY_TFMESSAGE_HASH


@pytest.fixture(scope="module")
def fresh_build(tmp_path_factory):
    """The build script run on a fresh copy of the tracked interface sources, into a temporary prefix."""
    root = tmp_path_factory.mktemp("fresh_interfaces")
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "interfaces"], cwd=REPO, check=True,
                           capture_output=True, text=True).stdout.split()
    for name in files:
        target = root / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, target)
    install = root / "install"
    result = subprocess.run(
        [sys.executable, str(root / "interfaces" / "build_interfaces.py"), "--force",
         "--install-base", str(install), "--build-base", str(root / "build")],
        capture_output=True, text=True, timeout=1100)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return install, result.stdout


def test_fresh_build_has_the_upstream_hash(fresh_build):
    install, printed = fresh_build
    assert f"tf2_msgs/msg/TFMessage: {JAZZY_TFMESSAGE_HASH}" in printed
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / "tf2_msgs").is_file()
    assert (install / "share" / "tf2_msgs" / "msg" / "TFMessage.msg").is_file()
    # what `ros2 interface show tf2_msgs/msg/TFMessage` looks up (ros2cli is not in the wheels)
    interfaces, prefix = indexed_interfaces(install, "tf2_msgs")
    assert "msg/TFMessage.msg" in interfaces.split()
    assert Path(prefix, "share", "tf2_msgs", "msg", "TFMessage.msg").read_text().split() == \
        ["geometry_msgs/TransformStamped[]", "transforms"]


def test_fresh_build_publishes_what_the_venvs_tf2_msgs_reads(fresh_build, tmp_path):
    """A process on the fresh build publishes over DDS; this process (the venv's tf2_msgs) receives."""
    from tf2_msgs.msg import TFMessage

    from ros_probe import RosProbe

    install, _ = fresh_build
    env = runtime_environment(install)
    env["PYTHONPATH"] = os.pathsep.join([env["PYTHONPATH"], str(REPO)])
    publisher = subprocess.Popen([sys.executable, "-c", PUBLISHER], env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True, start_new_session=True)
    probe = RosProbe("fresh_tf2_msgs_probe")
    try:
        imported_from = publisher.stdout.readline().strip()
        assert imported_from.startswith(str(install)), (imported_from, publisher.stderr.read() if publisher.poll() else "")
        probe.subscribe("/tf_static", TFMessage, latched=True)
        (message,) = probe.wait_for_messages("/tf_static", 1, 60)
        (t,) = message.transforms
        assert (t.header.frame_id, t.child_frame_id, t.header.stamp.sec, t.header.stamp.nanosec) == ("world", "fresh_frame", 12, 345)
        assert (t.transform.translation.x, t.transform.rotation.z, t.transform.rotation.w) == (0.25, 0.6, 0.8)
        (info,) = probe.node.get_publishers_info_by_topic("/tf_static")
        assert str(info.topic_type_hash) == JAZZY_TFMESSAGE_HASH
    finally:
        probe.close()
        stop_process_group(publisher)


GRASP_CELL_INTERFACES = ("msg/ActionCandidate", "msg/ActionOutcome", "srv/GetActionCandidates")


def documented_hashes() -> dict:
    """{"grasp_cell_interfaces/kind/Name": hash} from msgs_doc/interfaces.md's table."""
    text = (REPO / "msgs_doc" / "interfaces.md").read_text()
    return dict(re.findall(r"^\| `(grasp_cell_interfaces/\w+/\w+)` \| `(RIHS01_[0-9a-f]{64})` \|$", text, re.MULTILINE))


def test_fresh_build_prints_the_documented_hashes_of_grasp_cell_interfaces(fresh_build):
    install, printed = fresh_build
    documented = documented_hashes()
    assert sorted(documented) == sorted(f"grasp_cell_interfaces/{name}" for name in GRASP_CELL_INTERFACES)
    for name, type_hash in documented.items():
        assert f"{name}: {type_hash}" in printed, (name, printed[-2000:])
    # what `ros2 interface show` and `ros2 interface list` look up: the service is indexed beside the messages
    interfaces, _ = indexed_interfaces(install, "grasp_cell_interfaces")
    assert {f"{name}.srv" if name.startswith("srv/") else f"{name}.msg" for name in GRASP_CELL_INTERFACES} <= \
        set(interfaces.split())


def test_the_venv_serves_and_calls_grasp_cell_interfaces_in_one_process():
    """As a console script would, nothing sourced: the service and the outcome message work through rclpy (a call
    answered, an outcome serialised and read back)."""
    env = {key: value for key, value in os.environ.items()
           if key not in ("PYTHONPATH", "LD_LIBRARY_PATH", "AMENT_PREFIX_PATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE")}
    script = textwrap.dedent("""
        import rclpy
        from rclpy.serialization import deserialize_message, serialize_message
        from grasp_cell_interfaces.msg import ActionCandidate, ActionOutcome
        from grasp_cell_interfaces.srv import GetActionCandidates
        outcome = ActionOutcome(primitive="grasp", lifted_shapes=["cube"], executed=True)
        assert deserialize_message(serialize_message(outcome), ActionOutcome) == outcome
        rclpy.init()
        node = rclpy.create_node("interfaces_probe")
        def serve(request, response):
            response.success = True
            response.candidates = [ActionCandidate(primitive=p, rotation=request.top_k) for p in request.primitives]
            return response
        node.create_service(GetActionCandidates, "probe_candidates", serve)
        client = node.create_client(GetActionCandidates, "probe_candidates")
        assert client.wait_for_service(timeout_sec=30)
        future = client.call_async(GetActionCandidates.Request(primitives=["grasp", "push"], top_k=3))
        rclpy.spin_until_future_complete(node, future, timeout_sec=30)
        print([(c.primitive, c.rotation) for c in future.result().candidates])
    """)
    result = subprocess.run([sys.executable, "-c", script], env=env, cwd="/", capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().splitlines()[-1] == "[('grasp', 3), ('push', 3)]"


def test_a_build_folder_configured_from_another_checkout_is_built_afresh(tmp_path):
    """CMake refuses a build folder configured from other sources (a worktree's build into the shared venv, then the
    main checkout's): the script removes such a folder and keeps its own."""
    for package, home in (("tf2_msgs", "/elsewhere/interfaces/tf2_msgs"),
                          ("grasp_cell_interfaces", str(HERE / "grasp_cell_interfaces"))):
        folder = tmp_path / "build" / package
        folder.mkdir(parents=True)
        (folder / "CMakeCache.txt").write_text(f"# cache\nCMAKE_HOME_DIRECTORY:INTERNAL={home}\n")
    assert forget_foreign_builds(["tf2_msgs", "grasp_cell_interfaces"], tmp_path) == ["tf2_msgs"]
    assert not (tmp_path / "build" / "tf2_msgs").exists()
    assert (tmp_path / "build" / "grasp_cell_interfaces" / "CMakeCache.txt").is_file()
