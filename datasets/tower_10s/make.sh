#!/usr/bin/env bash
# Re-record the dataset on purpose (after a change to the onboard stack), from the repo root.
set -euo pipefail
out=$(mktemp -d)
# the paper's expect without its settling bound, which needs more than 10 s (the worker starts
# walking at 10 s): a replay of the dataset is judged by it (exit 0)
.venv/bin/dvnfc simulate --duration 10 --set camera.width_px=160 --set camera.height_px=120 --out "$out/run" --force \
  --set 'expect={visibility_any_min: 0.99, collisions_max: 0, min_obstacle_clearance_m_min: 0.5, min_uav_separation_m_min: 1.0, min_human_distance_m_min: 2.0, human_rmse_m_max: 0.35}'
cp "$out/run/run.mcap" "$out/run/scenario.yaml" datasets/tower_10s/
.venv/bin/dvnfc replay bag datasets/tower_10s/run.mcap --out "$out/replay" --json > "$out/replay.json"
.venv/bin/python - "$out/replay.json" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))["metrics"]
keep = {k: m[k] for k in ("steps", "frames", "detections", "human_rmse_m")}
open("datasets/tower_10s/expected_replay.json", "w").write(json.dumps(keep, indent=2, sort_keys=True) + "\n")
PY
sha256sum datasets/tower_10s/run.mcap
