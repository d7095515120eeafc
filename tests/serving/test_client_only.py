"""The robot side with only NumPy, msgpack and websockets: ``pip install "rtc[client]"``."""

import subprocess
import sys
import textwrap
import threading

import pytest

from rtc.serving.policies import build_factory
from rtc.serving.server import ServerConfig

ROBOT = textwrap.dedent(
    """
    import sys, time

    class Unimportable:  # as on a robot computer without them
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("jax", "jaxlib", "flax", "optax", "torch", "matplotlib", "kinetix"):
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)

    sys.meta_path.insert(0, Unimportable())
    import numpy as np
    from rtc.runtime import RealTimeController
    from rtc.serving import RemotePolicy

    # the server compiles the method on its first request: over the default 10 s reply timeout,
    # and near a minute, on a busy 2-core machine
    policy = RemotePolicy(sys.argv[1], method="rtc", request_timeout_s=120)
    with RealTimeController(policy, method="rtc", dt=0.01, min_execution_horizon=4) as ctrl:
        deadline = time.monotonic() + 240
        step = 0
        while len(ctrl.inferences) < 4 and time.monotonic() < deadline:
            action = ctrl.get_action(np.float32(step))
            assert action.shape == (2,) and np.all(np.isfinite(action))
            step += 1
            time.sleep(0.01)
    heavy = sorted({m.split(".")[0] for m in sys.modules} & {"jax", "flax", "optax", "torch", "matplotlib"})
    print("inferences", len(ctrl.inferences), "heavy", heavy)
    """
)


def test_the_controller_and_remote_policy_run_without_jax_flax_or_torch():
    with build_factory("obstacle").server(ServerConfig(port=0)) as server:
        done = subprocess.run(
            [sys.executable, "-c", ROBOT, f"ws://127.0.0.1:{server.port}"],
            capture_output=True,
            text=True,
            timeout=300,
        )
    assert done.returncode == 0, done.stderr
    count = int(done.stdout.split()[1])
    assert count >= 4 and "heavy []" in done.stdout, done.stdout


def test_the_cli_names_the_extra_a_robot_side_install_lacks():
    blocked = ROBOT.split("import numpy as np")[0]  # the same unimportable modules, nothing else
    script = blocked + "from rtc.cli import main\nmain(['demo'])\n"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and "is not installed: pip install 'rtc[bench]'" in done.stderr, done.stderr


def test_remote_policy_talks_to_a_plain_openpi_server():
    """openpi's protocol: the observation dict is the message, the reply a plain chunk."""
    import numpy as np
    from websockets.sync.server import serve

    from rtc.runtime import RealTimeController
    from rtc.serving import RemotePolicy, wire

    seen = []

    def openpi_like(ws):
        ws.send(wire.packb({}))  # openpi's metadata is whatever the policy config says
        for frame in ws:
            obs = wire.unpackb(frame)
            seen.append(sorted(obs))
            ws.send(wire.packb({"actions": np.full((10, 7), obs["joints"][0]), "server_timing": {"infer_ms": 1.0}}))

    with serve(openpi_like, "127.0.0.1", 0) as server:
        threading.Thread(target=server.serve_forever, daemon=True).start()
        url = f"ws://127.0.0.1:{server.socket.getsockname()[1]}"
        with pytest.raises(ValueError, match="method='naive'"):
            RemotePolicy(url, method="rtc", protocol="openpi", horizon=10, action_dim=7)
        policy = RemotePolicy(url, method="naive", protocol="openpi", horizon=10, action_dim=7)
        obs = {"joints": np.full(7, 0.5, np.float32), "prompt": "pick"}
        with RealTimeController(policy, method="naive", dt=0.01) as ctrl:
            assert np.allclose(ctrl.get_action(obs), 0.5)
        assert seen[0] == ["joints", "prompt"]  # no "state" wrapper, no "rtc" map
        policy.close()
        server.shutdown()
