#!/usr/bin/env bash
# Published robot descriptions, loaded as published: fetches example-robot-data 6.0.0 from
# PyPI into the cache once (ANYmal B and C, Unitree Go2 and G1 among its robots), then
# stands each at zero action with its binding (actors/robots/bindings/) for 5 s and prints
# falls, foot contacts and control steps/s beside the built-in robots: the table in docs/results.md.
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release --bin rwm
DESCRIPTIONS="$RWM_CACHE/robot-descriptions"
R="$DESCRIPTIONS/cmeel.prefix/share/example-robot-data/robots"
if [ ! -d "$R/go2_description" ]; then
  rm -rf "$DESCRIPTIONS.partial" && mkdir -p "$DESCRIPTIONS.partial"
  python3 -m pip download --quiet --no-deps --disable-pip-version-check -d "$DESCRIPTIONS.partial" example-robot-data==6.0.0
  python3 -m zipfile -e "$DESCRIPTIONS.partial"/example_robot_data-6.0.0-*.whl "$DESCRIPTIONS.partial"
  rm -rf "$DESCRIPTIONS" && mv "$DESCRIPTIONS.partial" "$DESCRIPTIONS"
fi
B=actors/robots/bindings
out=$(mktemp)
run() { # label, then rwm check-robot flags
  local label="$1"; shift
  # check-robot prints its JSON and then fails when it found a problem: keep the JSON either way.
  json=$(target/release/rwm check-robot --envs 8 --seconds 5 "$@" 2>/dev/null | tail -n 1 || true)
  if [ "${json:0:1}" = "{" ]; then
    echo "$label|$json" >> "$out"
  else
    echo "$label|{\"error\": \"$(target/release/rwm check-robot --envs 1 --seconds 1 "$@" 2>&1 | tail -n 1 | tr '"' "'")\"}" >> "$out"
  fi
}
run "built-in anymal" --robot anymal
run "ANYmal B (anymal_b_simple_description)" --robot "$R/anymal_b_simple_description/robots/anymal.urdf" --binding $B/anymal_b.toml
run "ANYmal C (anymal_c_simple_description)" --robot "$R/anymal_c_simple_description/urdf/anymal.urdf" --binding $B/anymal_c.toml
run "ANYmal C without a binding" --robot "$R/anymal_c_simple_description/urdf/anymal.urdf"
run "Unitree Go2 (go2_description)" --robot "$R/go2_description/urdf/go2.urdf" --binding $B/go2.toml
run "built-in g1" --robot g1
run "Unitree G1 29 dof (g1_description)" --robot "$R/g1_description/urdf/g1_29dof_rev_1_0.urdf" --binding $B/g1.toml
run "built-in arm7" --robot arm7
run "Franka Panda (panda_description)" --robot "$R/panda_description/urdf/panda.urdf" --binding $B/panda.toml
run "Universal Robots UR5, 6 joints (ur_description)" --robot "$R/ur_description/urdf/ur5_robot.urdf" --binding $B/ur5.toml
python3 - "$out" <<'PY'
import json, re, sys
print("| robot | task | falls at zero action (5 s) | feet in contact (legs) / largest joint sag, TCP height, tool axis (arms) | control steps/s, one thread | problems |")
print("|---|---|---|---|---|---|")
for line in open(sys.argv[1]):
    label, js = line.rstrip("\n").split("|", 1)
    r = json.loads(js)
    if "max_joint_deviation" in r:
        problems = "; ".join(r["warnings"]) or "none"
        z = ", ".join(f"{v:.2f}" for v in r["tcp_axis_z"])
        print(f"| {label} | {r['task']} | - | {r['max_joint_deviation']:.3f} rad, {r['tcp_height']:.2f} m, tool z ({z}) | {r['steps_per_second']:,.0f} | {problems} |")
        continue
    if "error" in r:
        text = re.sub(r"/\S*/([^/\s:]+)", r"\1", r["error"]).replace("rwm: error: ", "")
        print(f"| {label} | - | - | - | - | {text[:300]} |")
        continue
    feet = " / ".join(f"{100 * s:.0f} %" for s in r["foot_contact"])
    no_collider = [w.split('"')[1] for w in r["warnings"] if "has no collider" in w]
    no_ground = [w.split('"')[1] for w in r["warnings"] if "touched the ground in" in w]
    parts = ([f"no collider on {', '.join(no_collider)}"] if no_collider else []) + ([f"feet {', '.join(no_ground)} never touch the ground"] if no_ground else [])
    other = [w for w in r["warnings"] if "has no collider" not in w and "touched the ground in" not in w]
    problems = "; ".join(parts + other) or "none"
    print(f"| {label} | {r['task']} | {r['falls']} of {r['envs']} | {feet} | {r['steps_per_second']:,.0f} | {problems} |")
PY
rm -f "$out"
