# ToolGen on ROS 2. Two commands matter: `make demo` (the main job) and `make test` (the tests).
# Both run `make setup` first, which installs whatever is missing (idempotent, seconds when done).
SHELL := /bin/bash
VENV := $(CURDIR)/.venv
# Keep DDS discovery on this machine unless the caller chose otherwise.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: setup demo test test-slow test-ray lint clean demos train train-baselines examples image eval-paper eval-toolgen-shipped eval-oracle eval-lambda-sweep

setup:
	@bash scripts/setup.sh

demo: setup
	$(VENV)/bin/toolgen demo

lint: setup
	$(VENV)/bin/ruff check src tests
	$(VENV)/bin/ruff format --check src tests

test: lint
	$(VENV)/bin/python -m pytest -q

test-slow: setup
	$(VENV)/bin/python -m pytest -q -m slow -n 0

# Ray sends DNS and cloud-metadata probes off the machine even for a private local instance.
test-ray: setup
	$(VENV)/bin/python -m pytest -q -m ray -n 0

# The paper-size demonstration dataset (200 per task); resumable: rerun to continue. Not committed.
DEMOS_PER_TASK ?= 200
demos: setup
	$(VENV)/bin/toolgen demos generate --per-task $(DEMOS_PER_TASK) --out datasets/demos --workers 2

# Candidate ToolGen weights from that dataset (resumable: rerun continues where it stopped), shipped beside the
# default ones, not over them: promote them (git mv onto data/weights/toolgen.pt) only where `toolgen eval --methods
# toolgen --settings random-pose --goals-per-tool 5 --weights data/weights/candidate/toolgen.pt` beats the shipped
# weights on the same goals (README, the `toolgen train` row).
train: setup
	$(VENV)/bin/toolgen train --data datasets/demos --out runs/toolgen --config data/weights/toolgen_train.yaml \
		--resume --ship data/weights/candidate/toolgen.pt

# The shipped baselines (BC-E2E, BC-Joint, BC-Latent) from the same dataset; resumable.
train-baselines: setup
	$(VENV)/bin/toolgen train --network baselines --data datasets/demos --out runs/baselines \
		--config data/weights/baselines_train.yaml --resume --ship data/weights/baselines.pt

# The paper's tables (docs/results/paper: table.md, summary.json, results.png, episodes.jsonl; the clouds, GIFs and
# scoop goals stay there uncommitted): every method and setting, 10 held-out goals per task and tool, 3 novel tools
# per task, 1440 episodes. Resumable and long (about 14 h here): rerun to continue, commit the folder to keep it.
EVAL_METHODS := toolgen tfn-traj bc-joint bc-latent bc-e2e toolgen-reset-bc-latent toolgen-reset-tfn-traj scripted
eval-paper: setup
	$(VENV)/bin/toolgen eval --methods $(EVAL_METHODS) --settings novel train random-pose --goals-per-tool 10 \
		--novel-tools-per-task 3 --workers 2 --out docs/results/paper

# ToolGen alone with the weights shipped now (docs/results/toolgen-shipped): eval-paper's ToolGen episodes again (the
# same goals, tools and settings: 200 episodes, about 40 min here); resumable. A folder refuses other weights, so
# after shipping new ones, move the old folder aside (or keep it) and run this again.
eval-toolgen-shipped: setup
	$(VENV)/bin/toolgen eval --methods toolgen --settings novel train random-pose --goals-per-tool 10 \
		--novel-tools-per-task 3 --workers 2 --out docs/results/toolgen-shipped

# The TrajOpt oracle on its own budget (docs/results/oracle): an iteration runs the differentiable simulator at the
# task's particle count (about 70 s for Roll's 12800 on a quiet thread here, 168 s for the Large scoop's 30976 on
# shared cores), so 5 iterations on 3 held-out goals per task with the training tools: 12 episodes, 12-20 min each.
eval-oracle: setup
	$(VENV)/bin/toolgen eval --methods trajopt --settings train --goals-per-tool 3 --trajopt-iterations 5 \
		--workers 2 --out docs/results/oracle

# The appendix's lambda_c x lambda_r sweep (0.01, 0.1, 0.5 each) of ToolGen on the same novel tools, the generated
# trajectories fixed by the seed: 3 goals per task and tool (324 episodes, about 3.5 h here); resumable.
eval-lambda-sweep: setup
	$(VENV)/bin/toolgen eval --lambda-sweep --goals-per-tool 3 --novel-tools-per-task 3 --workers 2 \
		--out docs/results/lambda-sweep

# The deployment image (docker/Dockerfile): docker build, or buildah where no Docker engine runs; idempotent.
image:
	@bash scripts/build_image.sh

examples: setup
	$(VENV)/bin/toolgen demos examples datasets/demos --out data/examples

clean:
	rm -rf ros2_ws/build ros2_ws/log .pytest_cache .ruff_cache out
