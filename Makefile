# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Every extra that the demo and the tests use.
EXTRAS := dev,pusht,fast,vision,baselines,maze,adroit,ray,robomimic,formats,viz,docs
# torch first, pinned: its local CPU build (a looser pin pulls a multi-GB CUDA build)
TORCH := torch==2.13.0
ROBOSUITE := robosuite==1.5.2
# pytest-xdist's workers for `make test` and `make aloha-check` (0: one process)
TEST_WORKERS ?= auto

.PHONY: wheel-check docs why install demo test generate-pusht ship-pusht-generated studies results-pusht-generated bench-executors \
	study-composition \
	results-pusht results-pusht-pixels pose-encoder vae-encoder pca-encoder \
	dp-baseline results-baselines compare results-maze results-adroit bench report clean \
	generate-robomimic tune-robomimic dp-robomimic results-robomimic lerobot-env lerobot-check lerobot-check-declared tune-pusht-declared declared-check \
	aloha-env aloha-check aloha-stages results-aloha-curve generate-aloha results-aloha generate-aloha-images train-aloha \
	results-aloha-pixels

$(STAMP): pyproject.toml Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet $(TORCH)
	$(PY) -m pip install --quiet -e '.[$(EXTRAS)]'
	# robosuite without its declared dependencies (mink==0.0.5 pins numpy 1.x; gpi uses
	# neither mink nor the teleoperation devices); what it imports is in the robomimic extra
	$(PY) -m pip install --quiet --no-deps $(ROBOSUITE)
	# the search kernels compiled once here, not during the first policy's act
	$(VENV)/bin/gpi warmup --quiet
	touch $(STAMP)

install: $(STAMP)

# The main job: GPI on PushT (state), Diffusion Policy's protocol, on the embedded demos.
demo: $(STAMP)
	$(VENV)/bin/gpi example2d --out out/example2d
	$(VENV)/bin/gpi eval pusht --obs state --protocol dp --out out/pusht_dp/results.json

# The numbers in README and docs/results.md (about 15 minutes on 2 cores).
# The human-demo rows (tuned preset, and the paper's own settings on its protocol);
# the default policy (human + generated demos) is results-pusht-generated's.
results-pusht: $(STAMP)
	$(VENV)/bin/gpi eval pusht --demos human --protocol dp --out results/pusht_state_dp.json --quiet
	$(VENV)/bin/gpi eval pusht --demos human --protocol heldout \
	  --out results/pusht_state_heldout.json --quiet
	$(VENV)/bin/gpi eval pusht --demos human --protocol paper \
	  --out results/pusht_state_paper.json --quiet
	$(VENV)/bin/gpi eval pusht --demos human --preset paper --protocol paper \
	  --out results/pusht_state_paper_preset.json --quiet
	$(MAKE) report

# Demonstrations GPI generates for itself (protocols.md's reserved seeds): round 1 from
# the human demos; round 2 from human + round 1; round 1b from the human demos again, on
# the next seeds (about 2 minutes each on 2 cores).
G := out/generated
GENERATED := $(G)/round1.zarr $(G)/round2.zarr $(G)/round1b.zarr
$(G)/round1.zarr: | $(STAMP)
	$(VENV)/bin/gpi data generate pusht --preset tuned --seeds 10000000:10001000 --out $@ --quiet
$(G)/round2.zarr: $(G)/round1.zarr
	$(VENV)/bin/gpi data generate pusht --preset tuned --seeds 10001000:10002000 \
	  --extra-demos $(G)/round1.zarr --out $@ --quiet
$(G)/round1b.zarr: | $(STAMP)
	$(VENV)/bin/gpi data generate pusht --preset tuned --seeds 10002000:10003000 --out $@ --quiet
generate-pusht: $(GENERATED)
# The set gpi ships (gpi/data/pusht_generated.npz, the default --demos human+generated):
# round 1 with every episode that took more than 60 steps from first coming near the
# goal (reward >= 0.9) to success cut after that state (docs/pusht.md: chosen on the
# tune and study seeds). The same seeds and policy as round 1, so the same episodes.
SHIPPED_GENERATED := $(G)/round1_near60.zarr
$(SHIPPED_GENERATED): | $(STAMP)
	$(VENV)/bin/gpi data generate pusht --preset tuned --seeds 10000000:10001000 \
	  --near-goal-steps 60 --out $@ --quiet
SHIPPED_SOURCE := gpi data generate pusht --preset tuned --seeds 10000000:10001000 \
  --near-goal-steps 60 (round 1: from the 206 human demos, tuned preset; the episodes that \
  circled near the goal cut there)
ship-pusht-generated: $(SHIPPED_GENERATED)
	$(PY) -c "from gpi.tasks.pusht.generate import write_shipped_generated as w; \
	  print(w('$<', 'src/gpi/data/pusht_generated.npz', '$(SHIPPED_SOURCE)'))"
# the demos study's generated sets: round 1; rounds 1 and 2; round 1 with round 1b
GENERATED_SETS := $(G)/round1.zarr $(G)/round1.zarr,$(G)/round2.zarr \
  $(G)/round1.zarr,$(G)/round1b.zarr

# The paper's ablations on the study seeds, from the tuned preset and from the paper's
# own settings (--resume keeps the points already done), then docs/studies.md. Add
# EXECUTOR="--executor ray --address HOST:PORT" to run them on a Ray cluster.
STUDIES := horizon k-frame noise lambdas subsample
STUDY_ORDER := horizon k-frame demos noise lambdas subsample
STUDY_PRESETS := tuned paper
EXECUTOR ?=
studies: $(STAMP) $(GENERATED)
	for p in $(STUDY_PRESETS); do \
	  for s in $(STUDIES); do \
	    $(VENV)/bin/gpi study pusht --study $$s --preset $$p --out results/studies/$$p/$$s \
	      --resume --quiet $(EXECUTOR) || exit 1; \
	  done; \
	  $(VENV)/bin/gpi study pusht --study demos --preset $$p --generated $(GENERATED_SETS) \
	    --out results/studies/$$p/demos --resume --quiet $(EXECUTOR) || exit 1; \
	done
	$(VENV)/bin/gpi study report \
	  $(foreach s,$(STUDY_ORDER),$(STUDY_PRESETS:%=results/studies/%/$(s))) \
	  --header docs/studies_intro.md --out docs/studies.md

# GPI with the generated demonstrations, the default of `gpi eval pusht` (--demos
# human+generated: the set shipped in gpi, round 1 chosen by the demos study on the
# study seeds, cut near the goal (ship-pusht-generated); the `generated` preset, chosen
# on the tune seeds among the changes in docs/sweeps/pusht_generated_candidates.md and
# docs/sweeps/pusht_generated_onefield.json); on tune, dp and heldout, beside the
# human-only heldout row in the same run; its failures sorted by cause; the state act
# latency at round 1's size (uncut), at the human set's, and at the largest set (rounds
# 1 and 2).
results-pusht-generated: $(STAMP) $(GENERATED)
	$(VENV)/bin/gpi eval pusht --protocol tune --out results/pusht_state_generated_tune.json --quiet
	$(VENV)/bin/gpi eval pusht --protocol dp --out results/pusht_state_generated_dp.json --quiet
	$(VENV)/bin/gpi eval pusht --protocol heldout \
	  --out results/pusht_state_generated_heldout.json --quiet
	$(VENV)/bin/gpi eval pusht --demos human --protocol heldout \
	  --out results/pusht_state_heldout.json --quiet
	$(PY) -m gpi.tasks.pusht.failures results/pusht_state_generated_heldout.json \
	  --out results/pusht_state_generated_heldout_failures.json
	$(VENV)/bin/gpi bench latency --extra-demos out/generated/round1.zarr --no-synthetic \
	  --backends blocks --json results/bench_latency_generated.json
	$(VENV)/bin/gpi bench latency --extra-demos $(GENERATED) --no-synthetic \
	  --backends blocks --json results/bench_latency_generated_largest.json
	$(MAKE) report

# The composition options (issue 40: mode-seeking, commitment, stall escape) at both
# presets on the tune seeds (where they are chosen), then the candidates worth reporting
# on heldout, state and pixels (the segment encoder): docs/studies.md#composition.
SW := docs/sweeps
study-composition: $(STAMP)
	for d in human default; do \
	  $(PY) -m gpi.bench.composition --demos $$d --protocol tune \
	    --json $(SW)/pusht_composition_$${d}_tune.json || exit 1; \
	done
	$(PY) -m gpi.bench.composition --demos human --protocol heldout \
	  --candidates preset,opt,commit0.2,mode,opt+commit0.2 --json $(SW)/pusht_composition_human_heldout.json
	$(PY) -m gpi.bench.composition --demos default --protocol heldout \
	  --candidates preset,mode,commit0.2,stall --json $(SW)/pusht_composition_default_heldout.json
	$(PY) -m gpi.bench.composition --demos human --protocol tune --obs pixels \
	  --candidates preset,opt+commit0.2 --json $(SW)/pusht_composition_pixels_human_tune.json
	$(PY) -m gpi.bench.composition --demos default --protocol tune --obs pixels \
	  --candidates preset --json $(SW)/pusht_composition_pixels_default_tune.json

# A user's task, tuned and checked without a simulator: PushT declared as a new user would
# (docs/sweeps/pusht_declared_start.toml: the paper's frame and metric, GPI's defaults),
# `gpi tune` on the tune seeds (about 10 minutes), the tuned declaration on heldout, and
# `gpi validate --rank`: how the held-out action error ranks the sweep's candidates.
PUSHT_ZARR := ../shared/data/pusht/pusht_cchi_v7_replay.zarr
tune-pusht-declared: $(STAMP)
	$(VENV)/bin/gpi tune --data $(PUSHT_ZARR) --spec docs/sweeps/pusht_declared_start.toml \
	  --env gym_pusht/PushT-v0 --workers 2 --out docs/sweeps/pusht_declared_tuned.toml
	$(VENV)/bin/gpi fit --data $(PUSHT_ZARR) --spec docs/sweeps/pusht_declared_tuned.toml \
	  --out out/pusht_declared_tuned.npz
	$(VENV)/bin/gpi eval env:gym_pusht/PushT-v0 --policy-file out/pusht_declared_tuned.npz \
	  --protocol heldout --out results/pusht_declared_tuned_heldout.json --quiet
	$(VENV)/bin/gpi validate --data $(PUSHT_ZARR) --rank docs/sweeps/pusht_declared_tuned.sweep.json \
	  --out results/pusht_validate_rank.json

# The benchmarks through their declarations (src/gpi/tasks/*/…toml), episode by episode
# beside the committed results of the task commands: PushT from the zarr (dp, heldout; the
# human demos, and the default policy with the generated set);
# robomimic Can (heldout) and Lift and Square (its first 20 seeds), ALOHA transfer-cube
# (joint frame, H = 100; the preset's object frame through the MJCF kinematics) and
# insertion (the preset), from their demos converted to LeRobot datasets (`make
# generate-robomimic`, `make generate-aloha` first), heldout;
# Adroit's four tasks from their first 100 expert demos (generated and cached on first
# use): Door beside its committed file, the others beside `gpi eval adroit` in this run
# (their committed files differ from the task command at 1 to 3 seeds, at the parent
# commit too: they were written by an earlier version).
DC := out/declared_check
declared-check: $(STAMP) aloha-env
	rm -rf $(DC) && mkdir -p $(DC)
	$(VENV)/bin/gpi fit --data $(PUSHT_ZARR) --spec src/gpi/tasks/pusht/spec.toml --out $(DC)/pusht.npz
	# the default policy: its declaration (the generated preset), with the generated demos
	# shipped in gpi appended
	$(VENV)/bin/gpi fit --data $(PUSHT_ZARR) --spec src/gpi/tasks/pusht/generated.toml \
	  --extra-data src/gpi/data/pusht_generated.npz --out $(DC)/pusht_default.npz
	for p in dp heldout; do \
	  $(VENV)/bin/gpi eval env:gym_pusht/PushT-v0 --policy-file $(DC)/pusht.npz --protocol $$p \
	    --out $(DC)/pusht_$$p.json --quiet || exit 1; \
	  $(VENV)/bin/gpi eval env:gym_pusht/PushT-v0 --policy-file $(DC)/pusht_default.npz \
	    --protocol $$p --out $(DC)/pusht_default_$$p.json --quiet || exit 1; \
	done
	$(VENV)/bin/gpi data convert $(ROBOMIMIC)/can_scripted.hdf5 $(DC)/can_lerobot --to lerobot
	$(VENV)/bin/gpi fit --data $(DC)/can_lerobot --spec src/gpi/tasks/robomimic/can.toml \
	  --out $(DC)/can.npz
	$(VENV)/bin/gpi eval env:gpi_robomimic/Can-v0 --policy-file $(DC)/can.npz --protocol heldout \
	  --out $(DC)/can_heldout.json --quiet
	# Lift and Square: the first 20 heldout seeds
	for tn in lift:Lift square:Square; do t=$${tn%%:*}; \
	  $(VENV)/bin/gpi data convert $(ROBOMIMIC)/$${t}_scripted.hdf5 $(DC)/$${t}_lerobot --to lerobot \
	    || exit 1; \
	  $(VENV)/bin/gpi fit --data $(DC)/$${t}_lerobot --spec src/gpi/tasks/robomimic/$$t.toml \
	    --out $(DC)/$$t.npz || exit 1; \
	  $(VENV)/bin/gpi eval env:gpi_robomimic/$${tn#*:}-v0 --policy-file $(DC)/$$t.npz \
	    --protocol heldout --seeds 200000:200020 --out $(DC)/$${t}_heldout20.json --quiet || exit 1; \
	done
	$(VENV)/bin/gpi data convert $(ALOHA)/transfer_cube_state $(DC)/tc_lerobot --to lerobot \
	  --state-key observations/qpos --state-key observations/env_state
	$(VENV)/bin/gpi fit --data $(DC)/tc_lerobot --spec src/gpi/tasks/aloha/transfer_cube_joints.toml \
	  --out $(DC)/tc.npz
	$(ALOHA_VENV)/bin/gpi eval env:gpi_aloha/TransferCube-v0 --policy-file $(DC)/tc.npz \
	  --protocol heldout --out $(DC)/tc_heldout.json --quiet
	# the preset's object frame through the MJCF model's kinematics (gym-aloha's: its venv)
	$(ALOHA_VENV)/bin/gpi fit --data $(DC)/tc_lerobot --spec src/gpi/tasks/aloha/transfer_cube.toml \
	  --out $(DC)/tc_object.npz
	$(ALOHA_VENV)/bin/gpi eval env:gpi_aloha/TransferCube-v0 --policy-file $(DC)/tc_object.npz \
	  --protocol heldout --out $(DC)/tc_object_heldout.json --quiet
	$(VENV)/bin/gpi data convert $(ALOHA)/insertion_state $(DC)/ins_lerobot --to lerobot \
	  --state-key observations/qpos --state-key observations/env_state
	$(ALOHA_VENV)/bin/gpi fit --data $(DC)/ins_lerobot --spec src/gpi/tasks/aloha/insertion.toml \
	  --out $(DC)/ins.npz
	$(ALOHA_VENV)/bin/gpi eval env:gpi_aloha/Insertion-v0 --policy-file $(DC)/ins.npz \
	  --protocol heldout --out $(DC)/ins_heldout.json --quiet
	for tn in door:Door hammer:Hammer pen:Pen relocate:Relocate; do t=$${tn%%:*}; \
	  $(PY) -c "from gpi.tasks.adroit.generate import default_adroit_demos, save_adroit_demos; \
	    save_adroit_demos(default_adroit_demos('$$t', 100, progress=False), '$(DC)/$${t}_demos.npz')" \
	    || exit 1; \
	  $(VENV)/bin/gpi data convert $(DC)/$${t}_demos.npz $(DC)/$${t}_lerobot --to lerobot || exit 1; \
	  $(VENV)/bin/gpi fit --data $(DC)/$${t}_lerobot --spec src/gpi/tasks/adroit/$$t.toml \
	    --out $(DC)/$$t.npz || exit 1; \
	  $(VENV)/bin/gpi eval env:AdroitHand$${tn#*:}-v1 --policy-file $(DC)/$$t.npz --protocol eval \
	    --out $(DC)/$${t}_eval.json --quiet || exit 1; \
	  $(VENV)/bin/gpi eval adroit --task $$t --demos $(DC)/$${t}_demos.npz --seeds $(ADROIT_SEEDS) \
	    --out $(DC)/$${t}_task.json --quiet || exit 1; \
	done
	# Door from the 25 human demos, the user's path: a LeRobot dataset, Door's declaration
	# with the task row's flags, the env's own loop (docs/adroit.md)
	$(VENV)/bin/gpi data convert ../shared/data/adroit/door_human_demos.npz \
	  $(DC)/door_human_lerobot --to lerobot
	$(VENV)/bin/gpi fit --data $(DC)/door_human_lerobot --spec src/gpi/tasks/adroit/door.toml \
	  --horizon 18 --plan-rate 1.5 --beta 3 --out $(DC)/door_human.npz
	$(VENV)/bin/gpi eval env:AdroitHandDoor-v1 --policy-file $(DC)/door_human.npz \
	  --protocol eval --out $(DC)/door_human_eval.json --quiet
	$(PY) -m gpi.bench.declared_check \
	  --pair pusht-dp $(DC)/pusht_dp.json results/pusht_state_dp.json \
	  --pair pusht-heldout $(DC)/pusht_heldout.json results/pusht_state_heldout.json \
	  --pair pusht-default-dp $(DC)/pusht_default_dp.json results/pusht_state_generated_dp.json \
	  --pair pusht-default-heldout $(DC)/pusht_default_heldout.json \
	    results/pusht_state_generated_heldout.json \
	  --pair robomimic-can-heldout $(DC)/can_heldout.json results/robomimic_can_gpi.json \
	  --pair robomimic-lift-heldout-20 $(DC)/lift_heldout20.json results/robomimic_lift_gpi.json \
	  --pair robomimic-square-heldout-20 $(DC)/square_heldout20.json \
	    results/robomimic_square_gpi.json \
	  --pair aloha-transfer-cube-joints-heldout $(DC)/tc_heldout.json \
	    results/aloha_transfer_cube_state_h100.json \
	  --pair aloha-transfer-cube-object-heldout $(DC)/tc_object_heldout.json \
	    results/aloha_transfer_cube_state.json \
	  --pair aloha-insertion-object-heldout $(DC)/ins_heldout.json \
	    results/aloha_insertion_state.json \
	  --pair adroit-door-100-demos $(DC)/door_eval.json results/adroit_door_100.json \
	  --pair adroit-door-human-demos $(DC)/door_human_eval.json results/adroit_door_human.json \
	  --pair adroit-hammer-vs-task $(DC)/hammer_eval.json $(DC)/hammer_task.json \
	  --pair adroit-pen-vs-task $(DC)/pen_eval.json $(DC)/pen_task.json \
	  --pair adroit-relocate-vs-task $(DC)/relocate_eval.json $(DC)/relocate_task.json \
	  --json results/declared_check.json

# One study (20 points x 50 episodes) on the local pool and on Ray, 1 and 2 workers.
bench-executors: $(STAMP)
	$(VENV)/bin/gpi bench executors --json results/bench_executors.json

# PushT from pixels through the four encoders: the pose-based ones on dp and heldout,
# the latent ones on dp, on the human demos and on the human + generated ones (about
# 50 minutes).
results-pusht-pixels: $(STAMP)
	for enc in segment pose vae pca; do \
	  for proto in dp heldout; do \
	    if [ $$proto = heldout ] && [ $$enc = vae -o $$enc = pca ]; then continue; fi; \
	    $(VENV)/bin/gpi eval pusht --obs pixels --encoder $$enc --protocol $$proto \
	      --out results/pusht_pixels_$${enc}_$$proto.json --quiet || exit 1; \
	  done; \
	done
	# the latent encoders on the human + generated demos: the generated states drawn by
	# gym-pusht and encoded once (cached in $$GPI_DATA_DIR/pusht_latents, 3-5 min each)
	for enc in vae pca; do \
	  $(VENV)/bin/gpi eval pusht --obs pixels --encoder $$enc --protocol dp \
	    --demos human+generated --out results/pusht_pixels_$${enc}_dp_generated.json \
	    --quiet || exit 1; \
	done
	$(MAKE) report

# Train the shipped pose head again (keypoints: spatial soft-argmax; 8 epochs, about
# 15 minutes on this CPU).
pose-encoder: $(STAMP)
	$(VENV)/bin/gpi train encoder pusht --kind pose --arch keypoints --epochs 8 \
	  --out src/gpi/encoders/checkpoints/pusht_pose_keypoints \
	  --data ../shared/data/pusht/pusht_cchi_v7_replay.zarr

# Train the shipped VAE again (25 epochs, about 15 minutes on this CPU), and fit the
# PCA over the shipped pose backbone (a few minutes); each writes the demos' latents.
vae-encoder: $(STAMP)
	$(VENV)/bin/gpi train encoder pusht --kind vae \
	  --out src/gpi/encoders/checkpoints/pusht_vae \
	  --data ../shared/data/pusht/pusht_cchi_v7_replay.zarr

pca-encoder: $(STAMP)
	$(VENV)/bin/gpi train encoder pusht --kind pca \
	  --out src/gpi/encoders/checkpoints/pusht_pca \
	  --data ../shared/data/pusht/pusht_cchi_v7_replay.zarr

# Diffusion Policy, small size, trained on this CPU (30 epochs, about 30 minutes; the
# checkpoint, 36 MB with its EMA copy, stays out of the repository).
DP_CHECKPOINT ?= out/dp_small
dp-baseline: $(STAMP)
	$(VENV)/bin/gpi baseline train dp --size small --epochs 30 --out $(DP_CHECKPOINT)

# The baselines scored on dp (kNN, the small DP with both samplers; DDPM-100 takes
# about 20 minutes) and GPI beside them (gpi bench compare).
results-baselines: $(STAMP)
	$(VENV)/bin/gpi eval pusht --policy knn --protocol dp --out results/pusht_knn_dp.json --quiet
	$(VENV)/bin/gpi eval pusht --policy dp --checkpoint $(DP_CHECKPOINT) --sampler ddim10 \
	  --protocol dp --out results/pusht_dp_small_ddim10_dp.json --quiet
	$(VENV)/bin/gpi eval pusht --policy dp --checkpoint $(DP_CHECKPOINT) --sampler ddpm100 \
	  --protocol dp --out results/pusht_dp_small_ddpm100_dp.json --quiet
	$(MAKE) compare

compare: $(STAMP)
	$(VENV)/bin/gpi bench compare --dp-checkpoint $(DP_CHECKPOINT) --json results/compare.json
	$(MAKE) report

# The 2D mazes: 100 start/goal pairs each, plain and perturbed, and open-loop replay on
# umaze (about 10 minutes with the default demonstrations, cached after the first run).
# Adroit: GPI at 5000, 1000, 100 demos (largest first: the smaller sets are cut from
# the cached generation), the DAPG expert on the same seeds, the Door human demos
ADROIT_SEEDS := 1000000:1000100
results-adroit: $(STAMP)
	for t in door pen hammer relocate; do \
	  for n in 5000 1000 100; do \
	    $(VENV)/bin/gpi eval adroit --task $$t --n-demos $$n --seeds $(ADROIT_SEEDS) \
	      --out results/adroit_$${t}_$${n}.json --quiet || exit 1; \
	  done; \
	  $(VENV)/bin/gpi eval adroit --task $$t --policy expert --seeds $(ADROIT_SEEDS) \
	    --out results/adroit_$${t}_expert.json --quiet || exit 1; \
	done
	for n in 5000 1000 100; do \
	  $(VENV)/bin/gpi eval adroit --task door --n-demos $$n --k 1 --beta 1 --lambda2 0.5 \
	    --seeds $(ADROIT_SEEDS) --out results/adroit_door_k1_$$n.json --quiet || exit 1; \
	done
	# the 25 human demos: Door's preset with H = 18, a plan rate of 1.5 and β = 3, chosen
	# on the tune seeds with those demos (docs/adroit.md)
	$(VENV)/bin/gpi eval adroit --task door --demos ../shared/data/adroit/door_human_demos.npz \
	  --horizon 18 --plan-rate 1.5 --beta 3 --seeds $(ADROIT_SEEDS) \
	  --out results/adroit_door_human.json --quiet
	$(PY) -m gpi.tasks.adroit.failures results/adroit_door_human.json \
	  --out results/adroit_door_human_failures.json
	$(VENV)/bin/gpi eval adroit --task door --seeds 1000000:1000002 --video docs/figures --quiet
	$(MAKE) report

results-maze: $(STAMP)
	for mz in umaze medium large; do \
	  $(VENV)/bin/gpi eval maze --maze $$mz --seeds 0:100 --out results/maze_$$mz.json \
	    --video docs/figures --quiet || exit 1; \
	  $(VENV)/bin/gpi eval maze --maze $$mz --seeds 0:100 --perturb \
	    --out results/maze_$${mz}_perturb.json --quiet || exit 1; \
	done
	$(VENV)/bin/gpi eval maze --maze umaze --seeds 0:100 --follow replay \
	  --out results/maze_umaze_replay.json --quiet
	$(VENV)/bin/gpi eval maze --maze large --seeds 0:100 --paper-scale \
	  --out results/maze_large_1M.json --quiet
	$(MAKE) report

# Robomimic Lift, Can, Square (robosuite 1.5): 300 scripted demos per task on the reserved
# seeds, their replay check (all of Lift's, the first 50 of Can's and Square's), the sweep on tune seeds (ROBOMIMIC_TUNE), the small DP trained on the
# same demos with PushT's sample budget (30 epochs x 25,650 windows), then heldout (200
# episodes): GPI at 300/100/50 demos, kNN, the expert; DP on heldout; one video per task;
# the latency bench. Several hours on 2 cores (the DP training alone about 1.5 h).
ROBOMIMIC := out/robomimic
ROBOMIMIC_DP_EPOCHS := lift:42 can:15 square:18
generate-robomimic: $(STAMP)
	for t in lift can square; do \
	  $(VENV)/bin/gpi data generate robomimic --task $$t --out $(ROBOMIMIC)/$${t}_scripted.hdf5 \
	    --quiet || exit 1; \
	  n=$$([ $$t = lift ] && echo 300 || echo 50); \
	  $(VENV)/bin/gpi data replay $(ROBOMIMIC)/$${t}_scripted.hdf5 --demos $$n \
	    --json results/robomimic_$${t}_replay.json || exit 1; \
	done

# tune seeds per task: Lift's sweep ran on the first 50, Can's and Square's on the first 30
ROBOMIMIC_TUNE := lift:300000:300050 can:300000:300030 square:300000:300030
tune-robomimic: $(STAMP)
	for ts in $(ROBOMIMIC_TUNE); do t=$${ts%%:*}; \
	  $(VENV)/bin/gpi sweep robomimic --task $$t --demos $(ROBOMIMIC)/$${t}_scripted.hdf5 \
	    --seeds $${ts#*:} --workers 1 --out docs/sweeps/robomimic_$${t}_tune.json || exit 1; \
	done

dp-robomimic: $(STAMP)
	for te in $(ROBOMIMIC_DP_EPOCHS); do t=$${te%%:*}; \
	  $(VENV)/bin/gpi baseline train dp --size small --epochs $${te##*:} \
	    --robomimic $(ROBOMIMIC)/$${t}_scripted.hdf5 --out out/dp_robomimic_$$t --quiet || exit 1; \
	done

results-robomimic: $(STAMP)
	for t in lift can square; do d=$(ROBOMIMIC)/$${t}_scripted.hdf5; \
	  $(VENV)/bin/gpi eval robomimic --task $$t --demos $$d --protocol heldout \
	    --out results/robomimic_$${t}_gpi.json --quiet || exit 1; \
	  for n in 100 50; do \
	    $(VENV)/bin/gpi eval robomimic --task $$t --demos $$d --n-demos $$n --protocol heldout \
	      --stationary-tol 0 --out results/robomimic_$${t}_gpi_$$n.json --quiet || exit 1; \
	  done; \
	  $(VENV)/bin/gpi eval robomimic --task $$t --demos $$d --policy knn --protocol heldout \
	    --out results/robomimic_$${t}_knn.json --quiet || exit 1; \
	  $(VENV)/bin/gpi eval robomimic --task $$t --policy expert --protocol heldout \
	    --out results/robomimic_$${t}_expert.json --quiet || exit 1; \
	  $(VENV)/bin/gpi eval robomimic --task $$t --policy dp --checkpoint out/dp_robomimic_$$t \
	    --protocol heldout --out results/robomimic_$${t}_dp.json --quiet || exit 1; \
	  $(VENV)/bin/gpi eval robomimic --task $$t --demos $$d --seeds 200000:200001 \
	    --video docs/figures --quiet || exit 1; \
	done
	# Square's default is 600 demos (chosen on the tune seeds): its 300-demo point
	$(VENV)/bin/gpi eval robomimic --task square --demos $(ROBOMIMIC)/square_scripted.hdf5 \
	  --n-demos 300 --protocol heldout --out results/robomimic_square_gpi_300.json --quiet
	# Can's data curve (100 / 50 above) was run before its preset took stationary_tol 0.2:
	# its 300-demo point at that setting
	$(VENV)/bin/gpi eval robomimic --task can --demos $(ROBOMIMIC)/can_scripted.hdf5 \
	  --stationary-tol 0 --protocol heldout --out results/robomimic_can_gpi_stationary0.json --quiet
	# Square's failed episodes rerun and sorted by cause
	$(PY) -m gpi.tasks.robomimic.failures results/robomimic_square_gpi.json \
	  $(ROBOMIMIC)/square_scripted.hdf5 --out results/robomimic_square_failures.json
	$(VENV)/bin/gpi bench robomimic --demos lift=$(ROBOMIMIC)/lift_scripted.hdf5 \
	  can=$(ROBOMIMIC)/can_scripted.hdf5 square=$(ROBOMIMIC)/square_scripted.hdf5 \
	  --json results/bench_robomimic.json
	$(MAKE) report

# LeRobot 0.4.4 needs torch < 2.11 and torchvision, which do not load beside gpi's CPU
# torch 2.13: it lives in its own environment, with gpi and the plugin lerobot_policy_gpi
# (about 8 GB, mostly torch 2.9.1's CUDA build; pip takes it from the registry).
LEROBOT_VENV := .venv-lerobot
$(LEROBOT_VENV)/.installed: pyproject.toml plugins/lerobot_policy_gpi/pyproject.toml
	test -x $(LEROBOT_VENV)/bin/python || $(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/pip install --quiet --upgrade pip
	$(LEROBOT_VENV)/bin/pip install --quiet torch==2.9.1 torchvision==0.24.1
	$(LEROBOT_VENV)/bin/pip install --quiet 'lerobot[pusht]==0.4.4' pytest
	# no viz extra here: lerobot 0.4.4 pins rerun-sdk >= 0.24, < 0.27 (gpi's recordings use 0.41)
	$(LEROBOT_VENV)/bin/pip install --quiet -e . -e plugins/lerobot_policy_gpi
	touch $@

lerobot-env: $(LEROBOT_VENV)/.installed

# gym-aloha 0.1.5 needs mujoco < 3.9 and dm-control < 1.1; every other simulated task is
# pinned to mujoco 3.9 (robosuite 1.5.2): ALOHA lives in its own small environment
# (mujoco 3.8.1, dm-control 1.0.41, ~40 s to build), with gpi, its core extras and torch
# (the pixel policy's action CNN).
ALOHA_VENV := .venv-aloha
$(ALOHA_VENV)/.installed: pyproject.toml Makefile
	test -x $(ALOHA_VENV)/bin/python || $(PYTHON) -m venv $(ALOHA_VENV)
	$(ALOHA_VENV)/bin/pip install --quiet --upgrade pip
	$(ALOHA_VENV)/bin/pip install --quiet $(TORCH)
	$(ALOHA_VENV)/bin/pip install --quiet -e '.[aloha,vision,dev,viz]'
	touch $@

aloha-env: $(ALOHA_VENV)/.installed

# the ALOHA tests, in the ALOHA environment (the main venv skips them)
aloha-check: aloha-env
	$(ALOHA_VENV)/bin/python -m pytest -q -n $(TEST_WORKERS) -p no:cacheprovider tests/test_aloha_task.py \
	  tests/test_aloha_data.py tests/test_aloha_frames.py tests/test_aloha_segment.py

ALOHA := out/aloha
ALOHA_TASKS := transfer-cube:transfer_cube insertion:insertion
generate-aloha: aloha-env
	for tn in $(ALOHA_TASKS); do \
	  $(ALOHA_VENV)/bin/gpi data generate aloha --task $${tn%%:*} --no-images \
	    --out $(ALOHA)/$${tn#*:}_state --quiet || exit 1; \
	done

results-aloha: aloha-env
	for tn in $(ALOHA_TASKS); do t=$${tn%%:*}; n=$${tn#*:}; \
	  $(ALOHA_VENV)/bin/gpi sweep aloha --task $$t --demos $(ALOHA)/$${n}_state \
	    --from-preset --axes frame --workers 1 \
	    --out docs/sweeps/aloha_$${n}_frame_tune.json || exit 1; \
	  $(ALOHA_VENV)/bin/gpi eval aloha --task $$t --demos $(ALOHA)/$${n}_state \
	    --protocol heldout --out results/aloha_$${n}_state.json --quiet || exit 1; \
	  for h in 100 10 1; do \
	    $(ALOHA_VENV)/bin/gpi eval aloha --task $$t --demos $(ALOHA)/$${n}_state \
	      --protocol heldout --frame joints --horizon $$h \
	      --out results/aloha_$${n}_state_h$$h.json --quiet || exit 1; \
	  done; \
	done

# ALOHA's data curve on state: the preset (chosen at 50 demos; the object frame) on the
# first N of 200 scripted demos (seeds from 12,000,000; the first 50 are the set above),
# heldout, H = 100; and the joint frame's curve beside it
ALOHA_CURVE := 10 25 50 100 200
results-aloha-curve: aloha-env
	for tn in $(ALOHA_TASKS); do t=$${tn%%:*}; n=$${tn#*:}; \
	  test -d $(ALOHA)/$${n}_state_200 || $(ALOHA_VENV)/bin/gpi data generate aloha --task $$t \
	    --no-images --keep 200 --out $(ALOHA)/$${n}_state_200 --quiet || exit 1; \
	  for N in $(ALOHA_CURVE); do \
	    $(ALOHA_VENV)/bin/gpi eval aloha --task $$t --demos $(ALOHA)/$${n}_state_200 \
	      --n-demos $$N --protocol heldout --out results/aloha_$${n}_state_object_n$$N.json \
	      --quiet || exit 1; \
	    $(ALOHA_VENV)/bin/gpi eval aloha --task $$t --demos $(ALOHA)/$${n}_state_200 \
	      --n-demos $$N --protocol heldout --frame joints \
	      --out results/aloha_$${n}_state_n$$N.json --quiet || exit 1; \
	  done; \
	done

# ALOHA's sub-stage rates (ACT's Table I) for results written before runs recorded them:
# derived from each episode's max_reward, nothing rerun
aloha-stages: $(STAMP)
	$(PY) -c "import json, sys; from gpi.io import write_json; \
	  from gpi.tasks.aloha.env import restage; \
	  [write_json(f, restage(json.load(open(f)))) for f in sys.argv[1:]]" \
	  results/aloha_*_state_h*.json results/aloha_*_pixels.json

# the image policy: datasets with top-camera frames (~37 s an episode), the action CNN per
# task (stopped after the epoch past 38 minutes on this CPU), heldout rollouts from pixels,
# the latency / memory bench
generate-aloha-images: aloha-env
	for tn in $(ALOHA_TASKS); do \
	  $(ALOHA_VENV)/bin/gpi data generate aloha --task $${tn%%:*} \
	    --out $(ALOHA)/$${tn#*:}_images --quiet || exit 1; \
	done

CHECKPOINTS := src/gpi/encoders/checkpoints
train-aloha: $(STAMP)
	for tn in $(ALOHA_TASKS); do t=$${tn%%:*}; n=$${tn#*:}; \
	  $(VENV)/bin/gpi train encoder aloha --task $$t --data $(ALOHA)/$${n}_images \
	    --out $(CHECKPOINTS)/aloha_$${n}_action --epochs 100 --time-budget 38 --quiet \
	    || exit 1; \
	done

results-aloha-pixels: aloha-env
	for tn in $(ALOHA_TASKS); do t=$${tn%%:*}; n=$${tn#*:}; \
	  $(ALOHA_VENV)/bin/gpi eval aloha --task $$t --obs pixels --encoder segment \
	    --demos $(ALOHA)/$${n}_state --protocol heldout \
	    --out results/aloha_$${n}_pixels_segment.json --quiet || exit 1; \
	  $(ALOHA_VENV)/bin/gpi bench aloha-segment --task $$t --demos $(ALOHA)/$${n}_state \
	    --json results/aloha_$${n}_segment_bench.json || exit 1; \
	  $(ALOHA_VENV)/bin/gpi eval aloha --task $$t --obs pixels --encoder action --protocol heldout \
	    --out results/aloha_$${n}_pixels.json --video docs/figures --quiet || exit 1; \
	done
	$(VENV)/bin/gpi bench aloha --data transfer-cube=$(ALOHA)/transfer_cube_images \
	  insertion=$(ALOHA)/insertion_images --json results/aloha_pixels_bench.json

# GPI inside lerobot-eval (50 episodes, both PushT obs types, lerobot-eval's seeds from
# 1000) beside `gpi eval pusht --protocol lerobot` on the same seeds; the plugin's tests.
LEROBOT_OBS := state:environment_state_agent_pos pixels:pixels_agent_pos
lerobot-check: $(STAMP) lerobot-env
	$(LEROBOT_VENV)/bin/python -m pytest -q -p no:cacheprovider plugins/lerobot_policy_gpi/tests
	for pair in $(LEROBOT_OBS); do name=$${pair%%:*}; obs=$${pair#*:}; \
	  rm -rf out/lerobot_eval/$$name; \
	  $(LEROBOT_VENV)/bin/lerobot-eval --policy.type=gpi --policy.task=pusht --env.type=pusht \
	    --env.obs_type=$$obs --eval.n_episodes=50 --eval.batch_size=10 --seed=1000 \
	    --policy.device=cpu --output_dir=out/lerobot_eval/$$name > out/lerobot_eval_$$name.log 2>&1 \
	    || { tail -20 out/lerobot_eval_$$name.log; exit 1; }; \
	  grep -A1 "Overall Aggregated Metrics" out/lerobot_eval_$$name.log; \
	done
	$(VENV)/bin/gpi eval pusht --protocol lerobot --out results/pusht_lerobot_state.json --quiet
	$(VENV)/bin/gpi eval pusht --obs pixels --protocol lerobot \
	  --out results/pusht_lerobot_pixels.json --quiet
	$(PY) -m gpi.bench.lerobot_check \
	  --pair state out/lerobot_eval/state/eval_info.json results/pusht_lerobot_state.json \
	  --pair pixels out/lerobot_eval/pixels/eval_info.json results/pusht_lerobot_pixels.json \
	  --json results/lerobot_check.json
	$(MAKE) lerobot-check-declared

# A user's path into LeRobot: the PushT zarr converted to a LeRobot dataset, fitted with
# a declaration (src/gpi/tasks/pusht/lerobot.toml), lerobot-eval on that file beside
# `gpi eval env:gym_pusht/PushT-v0` on the same seeds, as it is (float64) and with
# observations and actions through float32 as LeRobot's tensors carry them.
LR_DECL := out/lerobot_declared
lerobot-check-declared: $(STAMP) lerobot-env
	rm -rf $(LR_DECL) && mkdir -p $(LR_DECL)
	$(VENV)/bin/gpi data convert ../shared/data/pusht/pusht_cchi_v7_replay.zarr $(LR_DECL)/data \
	  --to lerobot --fps 10
	$(VENV)/bin/gpi fit --data $(LR_DECL)/data --spec src/gpi/tasks/pusht/lerobot.toml \
	  --out $(LR_DECL)/policy.npz
	$(LEROBOT_VENV)/bin/lerobot-eval --policy.type=gpi --policy.policy_file=$(LR_DECL)/policy.npz \
	  --env.type=pusht --env.obs_type=environment_state_agent_pos --eval.n_episodes=50 \
	  --eval.batch_size=10 --seed=1000 --policy.device=cpu --output_dir=$(LR_DECL)/eval \
	  > $(LR_DECL)/eval.log 2>&1 || { tail -20 $(LR_DECL)/eval.log; exit 1; }
	for io in float64 float32; do \
	  $(VENV)/bin/gpi eval env:gym_pusht/PushT-v0 --policy-file $(LR_DECL)/policy.npz \
	    --protocol lerobot --io-dtype $$io --out $(LR_DECL)/gpi_$$io.json --quiet || exit 1; \
	done
	$(PY) -m gpi.bench.lerobot_check \
	  --pair declared-float64 $(LR_DECL)/eval/eval_info.json $(LR_DECL)/gpi_float64.json \
	  --pair declared-float32 $(LR_DECL)/eval/eval_info.json $(LR_DECL)/gpi_float32.json \
	  --json results/lerobot_check_declared.json

# The "Why did it do that?" page: one failed heldout episode of the default policy (seed
# 200001), its Rerun recording and figure, its overlay video and three of its frames.
WHY := out/why
# seed 200001 under the default as it was before stationary_tol 0.5 and the near-goal cut
# of the generated demos (docs/why.md)
FORMER_DEFAULT := --demos human --preset generated --extra-demos $(G)/round1.zarr \
  --stationary-tol 0
why: $(STAMP) $(G)/round1.zarr
	$(VENV)/bin/gpi viz pusht --seed 200001 $(FORMER_DEFAULT) --out $(WHY)/seed200001.rrd \
	  --plot docs/figures/why_pusht_seed200001.png --quiet
	$(VENV)/bin/gpi eval pusht --seed 200001 --episodes 1 --workers 1 $(FORMER_DEFAULT) \
	  --video $(WHY) --quiet
	cp $(WHY)/pusht_seed200001_policy0_fail.mp4 docs/figures/why_pusht_seed200001_fail.mp4
	$(PY) -c "import av, numpy as np, imageio.v3 as iio; \
	  f = [x.to_ndarray(format='rgb24') for x in av.open('$(WHY)/pusht_seed200001_policy0_fail.mp4').decode(video=0)]; \
	  iio.imwrite('docs/figures/why_pusht_seed200001_frames.png', np.concatenate([f[i] for i in (40, 130, 200)], axis=1))"

# Latency and memory per search backend (about 1 minute), then the engine's benchmark
# (first act, compile, steady state, runtime step, numpy pass, cKDTree; about 15 minutes)
# beside the source tree of BENCH_BASE (default: the parent commit), one run.
BENCH_BASE ?= HEAD^
bench: $(STAMP)
	$(VENV)/bin/gpi bench latency --json results/bench_latency.json --calls 100
	rm -rf out/bench-base && mkdir -p out/bench-base
	git archive $(BENCH_BASE) src | tar -x -C out/bench-base
	git rev-parse --short $(BENCH_BASE) > out/bench-base/COMMIT
	$(VENV)/bin/gpi bench engine --src out/bench-base/src --json results/bench_engine.json
	$(MAKE) report

# Every results file there is, in this order (a missing one is left out).
REPORT_FILES := $(wildcard results/pusht_state_generated_dp.json \
  results/pusht_state_generated_heldout.json results/pusht_state_generated_tune.json \
  results/pusht_state_dp.json results/pusht_state_heldout.json \
  results/pusht_state_paper.json results/pusht_state_paper_preset.json results/pusht_pixels_segment_dp.json \
  results/pusht_pixels_segment_heldout.json results/pusht_pixels_pose_dp.json \
  results/pusht_pixels_pose_heldout.json results/pusht_pixels_vae_dp.json \
  results/pusht_pixels_pca_dp.json results/pusht_pixels_vae_dp_generated.json \
  results/pusht_pixels_pca_dp_generated.json results/pusht_knn_dp.json \
  results/pusht_dp_small_ddim10_dp.json results/pusht_dp_small_ddpm100_dp.json \
  results/pusht_lerobot_state.json results/pusht_lerobot_pixels.json \
  results/maze_umaze.json results/maze_umaze_perturb.json results/maze_medium.json \
  results/maze_medium_perturb.json results/maze_large.json results/maze_large_perturb.json \
  results/maze_umaze_replay.json results/maze_large_1M.json \
  $(foreach t,door pen hammer relocate,$(foreach n,5000 1000 100 expert,results/adroit_$(t)_$(n).json)) \
  results/adroit_door_k1_5000.json results/adroit_door_k1_1000.json \
  results/adroit_door_k1_100.json results/adroit_door_human.json \
  $(foreach t,lift can square,$(foreach n,gpi gpi_100 gpi_50 knn dp expert,results/robomimic_$(t)_$(n).json)) \
  results/robomimic_can_gpi_stationary0.json results/robomimic_square_dp_dp.json \
  results/robomimic_square_gpi_300.json \
  $(foreach t,transfer_cube insertion,results/aloha_$(t)_state.json \
    $(foreach h,100 10 1,results/aloha_$(t)_state_h$(h).json) \
    $(foreach n,10 25 100 200,results/aloha_$(t)_state_object_n$(n).json) \
    $(foreach n,10 25 50 100 200,results/aloha_$(t)_state_n$(n).json) \
    results/aloha_$(t)_pixels_segment.json results/aloha_$(t)_pixels.json) \
  results/pusht_declared_tuned_heldout.json)
# the pages whose tables `gpi report` generates (<!-- report:NAME … --> blocks)
REPORT_PAGES := docs/pusht.md docs/maze.md docs/adroit.md docs/robomimic.md docs/aloha.md \
  docs/lerobot.md docs/speed.md docs/ray.md docs/method.md docs/own-robot.md
report: $(STAMP)
	$(VENV)/bin/gpi report $(REPORT_FILES) --bench results/bench_latency.json \
	  $(if $(wildcard results/compare.json),--compare results/compare.json) \
	  $(if $(wildcard results/lerobot_check.json),--lerobot results/lerobot_check.json) \
	  --executors results/bench_executors.json \
	  --out docs/results.md --readme README.md --pages $(REPORT_PAGES)

# The documentation site, strictly (every link and reference resolves) into site/.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --quiet --site-dir site

# The suite: the two environments built side by side, then the main suite, the ALOHA
# suite and the docs, each suite on every core (TEST_WORKERS, above).
test:
	$(MAKE) -j2 install aloha-env
	$(PY) -m pytest -q -n $(TEST_WORKERS)
	$(MAKE) aloha-check
	$(MAKE) docs

# The sdist and wheel of gpi-imitation and of the LeRobot plugin, `twine check`, the
# wheel's size and its data files; then a bare venv installed from the wheel (not
# editable, with the pusht extra) runs the CLI from outside the source tree.
DIST := out/dist
WHEEL_VENV := out/wheel-venv
wheel-check: $(STAMP)
	rm -rf $(DIST) $(WHEEL_VENV)
	$(PY) -m build --outdir $(DIST) .
	$(PY) -m build --outdir $(DIST) plugins/lerobot_policy_gpi
	$(PY) -m twine check $(DIST)/*
	$(PY) -c "import sys, zipfile, glob; \
	  w = glob.glob('$(DIST)/gpi_imitation-*.whl')[0]; z = zipfile.ZipFile(w); \
	  data = [i for i in z.infolist() if i.filename.endswith(('.npz', '.json', '.safetensors'))]; \
	  print(w, round(sum(i.file_size for i in z.infolist()) / 1e6, 1), 'MB unpacked,', \
	        len(data), 'data files,', round(sum(i.file_size for i in data) / 1e6, 1), 'MB'); \
	  names = z.namelist(); \
	  sys.exit(0 if all(f'gpi/data/{n}' in names for n in ('pusht_lowdim.npz', \
	    'pusht_generated.npz', 'PUSHT_LICENSE')) else 'the embedded demos are missing')"
	$(PYTHON) -m venv $(WHEEL_VENV)
	$(WHEEL_VENV)/bin/pip install --quiet "$$(ls $(DIST)/gpi_imitation-*.whl)[pusht,viz]"
	cd $(WHEEL_VENV) && bin/gpi --help > /dev/null && bin/gpi --version \
	  && bin/gpi example2d --out example2d && bin/gpi eval pusht --seeds 100000:100002 --quiet

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis
