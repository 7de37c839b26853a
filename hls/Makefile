# spikefuse HLS project — C-simulation with g++.
#
#   make csim                       build and replay $(GEN)/golden_*.txt (exit status = verdict)
#   make csim GEN=/path/to/gen      another generation (a folder written by export/to_hls.py;
#                                   absolute, or relative to hls/); each GEN builds in its own
#                                   build/<GEN> unless BUILD is given
#   make build BUILD=/tmp/b         only compile the testbench into $(BUILD)
#   make vectors                    regenerate gen/default (640x480) and gen/small (64x48)
#   make csim-tracker               the target tracker (src/spikefuse_tracker.cpp, no
#                                   sf_params.h): build tb_tracker into $(TRACKER_BUILD), write
#                                   golden vectors with spikefuse.export.tracker_golden (when
#                                   the Python is newer) and replay them (exit status = verdict)
#   make csim-tracker TRACKER_GOLDEN=/path/file.txt   replay another golden file
#   make build-tracker TRACKER_BUILD=/tmp/t           only compile tb_tracker
#   make clean
#
# Vitis HLS (csim, csynth, cosim on xc7z035 at 12 ns): vitis_hls -f run_hls.tcl (see README.md).

GEN ?= gen/small
BUILD ?= build/$(subst /,_,$(GEN))
CXX ?= g++
PYTHON ?= python
CXXFLAGS ?= -std=c++17 -O2 -Wall -Wextra -Wno-unknown-pragmas -Wno-unused-label -ffp-contract=off
VECTORS ?= $(sort $(wildcard $(GEN)/golden_*.txt))

SOURCES := src/spikefuse_filter.cpp src/spikefuse_fusion.cpp tb/tb_spikefuse.cpp
HEADERS := src/spikefuse.h src/sf_encode.h $(GEN)/sf_params.h tb/tb_tokens.h

.PHONY: build csim vectors build-tracker csim-tracker clean

build: $(BUILD)/tb_spikefuse

$(BUILD)/tb_spikefuse: $(SOURCES) $(HEADERS)
	@mkdir -p $(BUILD)
	$(CXX) $(CXXFLAGS) -I$(GEN) -Isrc $(SOURCES) -o $@

csim: $(BUILD)/tb_spikefuse
	@test -n "$(VECTORS)" || (echo "no golden_*.txt in $(GEN)"; exit 2)
	$(BUILD)/tb_spikefuse $(VECTORS)

vectors:
	cd .. && $(PYTHON) export/to_hls.py --out hls/gen/small --size 64x48 --hist-bin 10 --vectors random synthetic sim --overwrite
	cd .. && $(PYTHON) export/to_hls.py --out hls/gen/default --size 640x480 --hist-bin 10 --vectors synthetic --epochs 1 --overwrite

TRACKER_BUILD ?= build/tracker
TRACKER_GOLDEN ?= $(TRACKER_BUILD)/golden_tracker.txt
TRACKER_SOURCES := src/spikefuse_tracker.cpp tb/tb_tracker.cpp
TRACKER_PYTHON := ../spikefuse/fusion/kalman.py ../spikefuse/fusion/motion.py \
	../spikefuse/fusion/tracker.py ../spikefuse/export/tracker_golden.py

build-tracker: $(TRACKER_BUILD)/tb_tracker

$(TRACKER_BUILD)/tb_tracker: $(TRACKER_SOURCES) src/spikefuse_tracker.h tb/tb_tokens.h
	@mkdir -p $(TRACKER_BUILD)
	$(CXX) $(CXXFLAGS) -Isrc $(TRACKER_SOURCES) -o $@

$(TRACKER_BUILD)/golden_tracker.txt: $(TRACKER_PYTHON)
	@mkdir -p $(TRACKER_BUILD)
	cd .. && $(PYTHON) -m spikefuse.export.tracker_golden --out $(abspath $@)

csim-tracker: $(TRACKER_BUILD)/tb_tracker $(TRACKER_GOLDEN)
	$(TRACKER_BUILD)/tb_tracker --self-test
	$(TRACKER_BUILD)/tb_tracker $(TRACKER_GOLDEN)

clean:
	rm -rf $(BUILD) $(TRACKER_BUILD)
