"""Run with openpi's environment (.venv-openpi): openpi-server's stock WebsocketPolicyServer
serving a small policy (absolute joint targets: the state plus a ramp); every observation it
receives is logged as one JSON line (keys, shapes, the prompt) to argv[2]."""

import json
import sys

import numpy as np
from openpi_client import base_policy
from openpi_server.websocket_policy_server import WebsocketPolicyServer

H = 10
port, log_path = int(sys.argv[1]), sys.argv[2]


class Ramp(base_policy.BasePolicy):
    def infer(self, obs):
        with open(log_path, "a") as f:
            f.write(
                json.dumps(
                    {k: (list(v.shape) if isinstance(v, np.ndarray) else v) for k, v in obs.items()}
                )
                + "\n"
            )
        state = np.asarray(obs["observation/state"], np.float32)
        return {"actions": state[None, :] + 0.01 * np.arange(1, H + 1, dtype=np.float32)[:, None]}


WebsocketPolicyServer(
    Ramp(), host="127.0.0.1", port=port, metadata={"robot": "test"}
).serve_forever()
