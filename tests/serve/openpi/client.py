"""Run with openpi's environment (.venv-openpi): openpi-client's stock WebsocketClientPolicy
against a server; prints one JSON line per step (what the test compares)."""

import json
import sys

import numpy as np
from openpi_client import websocket_client_policy

port, api_key = int(sys.argv[1]), (sys.argv[2] if len(sys.argv) > 2 else None)
policy = websocket_client_policy.WebsocketClientPolicy("127.0.0.1", port, api_key=api_key)
meta = policy.get_server_metadata()
obs = {
    "observation/state": np.array([0.1, -0.2], np.float32),
    "observation/front": np.full((8, 8, 3), 3, np.uint8),
    "prompt": "pick the cube",
}
out = policy.infer(obs)
print(
    json.dumps(
        {
            "meta_keys": sorted(meta),
            "vlash_protocol": meta.get("vlash_protocol"),
            "actions": np.asarray(out["actions"]).tolist(),
            "dtype": str(np.asarray(out["actions"]).dtype),
            "server_timing": sorted(out["server_timing"]),
        }
    ),
    flush=True,
)
try:
    policy.infer({**obs, "observation/state": np.array([np.nan, 0.0], np.float32)})
    print(json.dumps({"error": None}))
except RuntimeError as e:  # openpi's client: the server's text frame
    print(json.dumps({"error": str(e)}), flush=True)
