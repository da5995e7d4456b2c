# The C host example (x86-64 Linux) over the C API, linked with the Rust static library built
# for the host:
#
#   make CASE=<dir with model.h> LIB=<libquadbev_capi.a> OUT=<build dir>
#
# LIB is `cargo build -p quadbev-capi --release` (target/release/libquadbev_capi.a); on a
# hosted target it carries Rust's std runtime, hence the system libraries below.
HERE := $(dir $(abspath $(lastword $(MAKEFILE_LIST))))
CC := gcc
CFLAGS := -std=c11 -O2 -Wall -Wextra -Werror -pedantic
INCLUDES := -I$(HERE)../../quadbev-capi/include -I$(CASE)
LIBS := -lpthread -ldl -lm -lrt -lutil -lgcc_s

$(OUT)/qb-host: $(HERE)main.c $(LIB) $(CASE)/model.h
	mkdir -p $(OUT)
	$(CC) $(CFLAGS) $(INCLUDES) $(HERE)main.c $(LIB) $(LIBS) -o $@
