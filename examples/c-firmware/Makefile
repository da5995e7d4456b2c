# The C firmware example: main.c over the C API (quadbev.h) linked with the Rust static
# library built for thumbv7em-none-eabihf, for QEMU's mps2-an500 (Cortex-M7).
#
#   make CASE=<case dir> LIB=<libquadbev_capi.a> OUT=<build dir>
#
# CASE holds blob.qbev, frames.bin, model.h and case.h (FirmwareCase::write_c_dir in
# quadbev-host; the test tests/c_firmware_qemu.rs writes them); LIB is
#   cargo build -p quadbev-capi --release --target thumbv7em-none-eabihf
HERE := $(dir $(abspath $(lastword $(MAKEFILE_LIST))))
CC := arm-none-eabi-gcc
CPU := -mcpu=cortex-m7 -mthumb -mfloat-abi=hard -mfpu=fpv5-sp-d16
CFLAGS := $(CPU) -std=c99 -O2 -g -ffreestanding -ffunction-sections -fdata-sections \
  -Wall -Wextra -Werror -pedantic
INCLUDES := -I$(HERE)../../quadbev-capi/include -I$(CASE) -Wa,-I$(CASE)
LDFLAGS := $(CPU) -nostdlib -T$(HERE)mps2-an500.ld -Wl,--gc-sections -Wl,-z,noexecstack \
  -Wl,-Map=$(OUT)/c-firmware.map
SRC := $(HERE)main.c $(HERE)startup.c $(HERE)semihosting.c $(HERE)case_data.S

$(OUT)/c-firmware.elf: $(SRC) $(LIB) $(CASE)/blob.qbev $(CASE)/frames.bin $(CASE)/model.h $(CASE)/case.h
	mkdir -p $(OUT)
	$(CC) $(CFLAGS) $(INCLUDES) $(SRC) $(LIB) -lgcc $(LDFLAGS) -o $@
