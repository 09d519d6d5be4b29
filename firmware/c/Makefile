# Standalone builds with the default (paper / akf-radio-tobit, 22.1184 MHz) parameters.
# `wingguard mcu-image SCENARIO --out FILE.hex` builds the flashable image for any scenario;
# `wingguard mcu-budget` and `wingguard mcu-check` drive the images on s51.
#
#   make            build/wg.ihx: the flashable firmware (drivers + cyclic executive)
#   make vectors    build/vectors.ihx: the compute under the open-loop vector harness
#   make clean
SDCC ?= sdcc
MODEL ?= --model-large --stack-auto
CFLAGS = -mmcs51 $(MODEL) --std-c99 -DWG_PHASE_PORT=0xa0 -Idefault -I.
# C8051F015: 32 KB flash less the reserved 0x7E00-0x7FFF, 256 B internal RAM, 2 KB XRAM
LDFLAGS = -mmcs51 $(MODEL) --code-size 32256 --iram-size 256 --xram-loc 0 --xram-size 2048
COMPUTE = wg_aids.c wg_akf.c wg_control.c wg_cycle.c wg_guard.c
FW = wg_main.c wg_fw.c wg_xbee.c $(COMPUTE)
VEC = sim_main.c $(COMPUTE)
HDR = wg.h wg_board.h wg_fw.h default/wg_params.h

build/wg.ihx: $(FW:%.c=build/%.rel)
	$(SDCC) $(LDFLAGS) -o $@ $^
	@tail -8 build/wg.mem

vectors: build/vectors.ihx
build/vectors.ihx: $(VEC:%.c=build/%.rel)
	$(SDCC) $(LDFLAGS) -o $@ $^

build/%.rel: %.c $(HDR) | build
	$(SDCC) $(CFLAGS) -c $< -o $@

build:
	mkdir -p build

clean:
	rm -rf build

.PHONY: clean vectors
