"""The robot side of remote inference (the engine, RemoteWorker, the wire codec) imports
neither torch nor LeRobot: checked in a fresh interpreter, where nothing else imported them."""

from __future__ import annotations

import subprocess
import sys


def test_the_client_side_imports_no_torch_and_no_lerobot():
    code = (
        "import sys\n"
        "import vlash.runtime.engine, vlash.runtime.remote, vlash.runtime.wire, vlash.runtime.clock\n"
        "print(sorted(m for m in ('torch', 'lerobot', 'transformers') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
