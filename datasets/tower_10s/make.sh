#!/usr/bin/env bash
# Re-record the dataset on purpose (after a change to the onboard stack), from the repo root.
set -euo pipefail
out=$(mktemp -d)
# exit 1 is the scenario's expect failing (its settling bound needs more than 10 s): still a recording
.venv/bin/dvnfc simulate --duration 10 --set camera.width_px=160 --set camera.height_px=120 --out "$out/run" --force \
  || [ $? -eq 1 ]
cp "$out/run/run.mcap" "$out/run/scenario.yaml" datasets/tower_10s/
.venv/bin/dvnfc replay bag datasets/tower_10s/run.mcap --out "$out/replay" --json > "$out/replay.json"
.venv/bin/python - "$out/replay.json" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))["metrics"]
keep = {k: m[k] for k in ("steps", "frames", "detections", "human_rmse_m")}
open("datasets/tower_10s/expected_replay.json", "w").write(json.dumps(keep, indent=2, sort_keys=True) + "\n")
PY
sha256sum datasets/tower_10s/run.mcap
