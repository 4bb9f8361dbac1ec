#!/usr/bin/env python3
"""Runs an exported policy in onnxruntime and compares it with uprise's own actions.

    uprise export --policy runs/X/policy.safetensors --out /tmp/p.onnx --samples /tmp/s.json
    python3 tools/check_onnx.py /tmp/p.onnx /tmp/s.json

Needs `pip install onnxruntime numpy`. Exits non-zero if any action differs by more than
1e-4 (float32 rounding of a few hundred multiply-adds).
"""
import json
import sys

import numpy as np
import onnxruntime as ort


def main():
    model, samples = sys.argv[1], sys.argv[2]
    s = json.load(open(samples))
    obs = np.asarray(s["obs"], dtype=np.float32)
    want = np.asarray(s["actions"], dtype=np.float32)
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    meta = sess.get_modelmeta().custom_metadata_map
    got = sess.run(["actions"], {"obs": obs})[0]
    err = float(np.abs(got - want).max())
    print(f"{model}: robot {meta.get('robot')}, {obs.shape[0]} observations of {obs.shape[1]}, "
          f"{got.shape[1]} actions; max |onnxruntime - uprise| = {err:.3g}")
    sys.exit(0 if err < 1e-4 else 1)


if __name__ == "__main__":
    main()
