# The two commands of README.md. Both install whatever is missing first (scripts/setup.sh).
VENV  := .venv
STAMP := $(VENV)/.lbdrake-installed

.PHONY: demo test setup reproduce family sweep sweep-sensors bench validate-safe-speed

$(STAMP): pyproject.toml scripts/setup.sh
	./scripts/setup.sh
	touch $(STAMP)

setup: $(STAMP)

# The blind-corner demo: seed 003 condition 3 with onboard sensing only, then connected.
demo: $(STAMP)
	$(VENV)/bin/lbdrake run diagrams/blind_corner.yaml --scenario condition_3 --set 'policy: onboard' --out out/demo/onboard
	$(VENV)/bin/lbdrake run diagrams/blind_corner.yaml --scenario condition_3 --set 'policy: connected' --out out/demo/connected

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

# Seed 003 tables 2 and 8 and the V2I robustness matrix (resumes from out/seed003).
reproduce: $(STAMP)
	$(VENV)/bin/lbdrake reproduce seed003 --jobs 2 --out out/seed003

# The scenario family checked against physics (33 cases on the sensor stack and the oracle; resumes).
family: $(STAMP)
	$(VENV)/bin/lbdrake reproduce family --jobs 2 --out out/family

# The 1,000-trial blind-corner sweep on the oracle reference with fast dynamics (4 ms plant and
# actuator step; outcomes agree with 1 ms, README), with its report (resumes).
sweep: $(STAMP)
	$(VENV)/bin/lbdrake sweep diagrams/blind_corner.yaml --scenario condition_3 \
	  --set 'perception_source: oracle' --set 'localization: ground_truth' \
	  --set 'simulation: {duration_s: 8.0, end_when_junction_cleared: true, plant_time_step_s: 0.004}' \
	  --vary 'policy=choice(onboard, onboard_cautious, connected, connected_cautious)' \
	  --vary 'agents[0].speed_mps=normal(2.975, 0.681, 1.5, 4.5)' \
	  --vary 'agents[0].start_s_m=uniform(-6.0, -3.0)' --vary 'ego.start_s_m=uniform(-1.5, -0.3)' \
	  --vary 'friction_mu=uniform(0.5, 0.85)' --vary 'v2i.latency_s=uniform(0.0, 0.5)' \
	  --vary 'v2i.loss=uniform(0.0, 0.5)' --trials 1000 --workers 2 --out out/sweep --resume --report \
	  --map 'agents[0].speed_mps,agents[0].start_s_m,collision' --map 'v2i.latency_s,v2i.loss,cleared'

# The same 1,000 trials (same draws and seeds) on the sensor stack in fast sensor mode: lidar,
# stereo (depth + SGBM noise law), the rendered pole camera at 15 fps (rendering only where a body
# moves) over V2I, scan matcher + EKF
# (resumes). bench/oracle_agreement.py pairs its rows with make sweep's.
sweep-sensors: $(STAMP)
	$(VENV)/bin/lbdrake sweep diagrams/blind_corner.yaml --scenario condition_3 \
	  --set 'ego.stereo.mode: fast' --set 'infrastructure_camera.rate_hz: 15.0' \
	  --set 'infrastructure_camera.render: changed_region' \
	  --set 'simulation: {duration_s: 8.0, end_when_junction_cleared: true, plant_time_step_s: 0.004}' \
	  --vary 'policy=choice(onboard, onboard_cautious, connected, connected_cautious)' \
	  --vary 'agents[0].speed_mps=normal(2.975, 0.681, 1.5, 4.5)' \
	  --vary 'agents[0].start_s_m=uniform(-6.0, -3.0)' --vary 'ego.start_s_m=uniform(-1.5, -0.3)' \
	  --vary 'friction_mu=uniform(0.5, 0.85)' --vary 'v2i.latency_s=uniform(0.0, 0.5)' \
	  --vary 'v2i.loss=uniform(0.0, 0.5)' --trials 1000 --workers 2 --out out/sweep-sensors --resume --report \
	  --map 'agents[0].speed_mps,agents[0].start_s_m,collision' --map 'v2i.latency_s,v2i.loss,cleared'

# lbdrake safe-speed's closed-loop validation on three junctions (seed 003's setback 0.75 m and
# generated 1.0 m and 1.25 m) with a pedestrian, and seed 003's RC car: sensor-level runs at 0.9
# and 1.2 x the physical limit, 3 worst-case timings each (resumes; README "Safe speed").
VALIDATE := $(VENV)/bin/lbdrake safe-speed diagrams/scenario_family.yaml --validate 3 --jobs 2
validate-safe-speed: $(STAMP)
	$(VALIDATE) --scenario pedestrian_onboard --out out/safe_speed_validation/pedestrian_setback_0p75
	$(VALIDATE) --scenario pedestrian_onboard --set 'junction.setback_m: 1.0' --out out/safe_speed_validation/pedestrian_setback_1p0
	$(VALIDATE) --scenario pedestrian_onboard --set 'junction.setback_m: 1.25' --out out/safe_speed_validation/pedestrian_setback_1p25
	$(VALIDATE) --scenario seed003_onboard --out out/safe_speed_validation/rc_car_seed003

bench: $(STAMP)
	$(VENV)/bin/python bench/run_all.py

# docs/scenario_reference.md from the scenario's config dataclasses (a test keeps it current).
.PHONY: docs
docs: $(STAMP)
	$(VENV)/bin/python scripts/scenario_reference.py
