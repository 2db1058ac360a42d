# swarmcov: `make run` and `make test` do all the set-up on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out/9r3i
STAMP  := $(VENV)/.installed

.PHONY: install run test bench paper clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[sim,test]'
	# bytecode written once: the generated dialect alone takes ~0.2 s to compile in every process
	$(BIN)/python -m compileall -q firmware protocol sitl groundstation
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/swarmcov run 9r3i --controller rafc --out $(OUT)

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/swarmcov bench

paper: $(STAMP)
	$(BIN)/swarmcov paper --out out/paper

clean:
	rm -rf $(VENV) out build *.egg-info
