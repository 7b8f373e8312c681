"""Opens a `foresight export --to safetensors` file with Python's `safetensors` package and checks
it against the JSON written beside it.

    pip install safetensors numpy
    python examples/python/check_safetensors.py policy.safetensors

Checks: every tensor the JSON lists is in the file with its shape and dtype float32, none more;
each tensor's bytes hash to the sha256 the exporter computed from the checkpoint's network;
every value is finite; the normalizer's statistics have the config's observation and action
sizes. Prints the tensors and the parameter count. Exits non-zero on the first mismatch.
"""

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
from safetensors import safe_open


def fail(msg: str) -> None:
    print(f"FAIL: {msg}")
    sys.exit(1)


def main() -> None:
    path = Path(sys.argv[1])
    meta = json.loads(path.with_suffix(".json").read_text())
    if meta["format"] != "foresight.policy-export" or meta["version"] != 1:
        fail(f"unexpected format {meta['format']} v{meta['version']}")
    listed = {t["name"]: t for t in meta["tensors"]}
    total = 0
    with safe_open(str(path), framework="numpy") as f:
        names = set(f.keys())
        if names != set(listed):
            fail(f"tensors differ: only in file {names - set(listed)}, only in JSON {set(listed) - names}")
        print(f"{path}: {len(names)} tensors, metadata {f.metadata()}")
        for name in sorted(names):
            a = f.get_tensor(name)
            want = listed[name]
            if list(a.shape) != want["shape"] or a.dtype != np.float32:
                fail(f"{name}: {a.dtype} {list(a.shape)}, expected float32 {want['shape']}")
            digest = hashlib.sha256(a.astype("<f4").tobytes()).hexdigest()
            if digest != want["sha256"]:
                fail(f"{name}: sha256 {digest} != {want['sha256']}")
            if not np.isfinite(a).all():
                fail(f"{name}: non-finite values")
            total += a.size
            print(f"  {name:<48} {str(list(a.shape)):<14} mean {a.mean():+.5f} std {a.std():.5f}")
    if total != meta["parameters"]:
        fail(f"{total} parameters, JSON says {meta['parameters']}")
    cfg, norm = meta["config"], meta["normalizer"]
    for part, dim in (("obs", cfg["obs_dim"]), ("action", cfg["action_dim"])):
        for stat, values in norm[part].items():
            if isinstance(values, list) and len(values) != dim:
                fail(f"normalizer.{part}.{stat} has {len(values)} values, config says {dim}")
    print(f"  {total} parameters; config obs_dim {cfg['obs_dim']}, action_dim {cfg['action_dim']}, "
          f"tasks {cfg['tasks']}; normalizer mode {norm['mode']}")
    print("OK")


if __name__ == "__main__":
    main()
