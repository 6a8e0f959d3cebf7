# Reference motor-driver firmware. `make` builds build/sea-driver (Linux port); see README.md.
CC ?= cc
CFLAGS ?= -O2
WARN := -std=c99 -Wall -Wextra -Werror
CORE_INC := -Iinclude -Igen
CORE_SRC := src/sea_clf.c src/sea_e2e.c src/sea_driver.c gen/sea_bench.c
LINUX_SRC := src/sea_app.c linux/main.c linux/msgpack_can.c
HDRS := $(wildcard include/*.h gen/*.h linux/*.h) Makefile
SAN := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g -O1
ARM_CC ?= arm-none-eabi-gcc
ARM_FLAGS := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os -ffunction-sections -fdata-sections

.PHONY: all lib fuzz san arm clean regen check-gen
all: build/sea-driver

build/sea-driver: $(CORE_SRC) $(LINUX_SRC) $(HDRS)
	@mkdir -p build
	$(CC) $(WARN) $(CFLAGS) $(CORE_INC) -Ilinux -o $@ $(CORE_SRC) $(LINUX_SRC) -lm

lib: build/libsea_core.so
build/libsea_core.so: $(CORE_SRC) test/shim.c $(HDRS)
	@mkdir -p build
	$(CC) $(WARN) $(CFLAGS) -fPIC -shared $(CORE_INC) -o $@ $(CORE_SRC) test/shim.c -lm

fuzz: build/fuzz_frames
build/fuzz_frames: $(CORE_SRC) test/fuzz_frames.c $(HDRS)
	@mkdir -p build
	$(CC) $(WARN) $(CFLAGS) $(CORE_INC) -o $@ $(CORE_SRC) test/fuzz_frames.c -lm

# AddressSanitizer + UndefinedBehaviorSanitizer: the driver and the fuzzer
san: build/san/sea-driver build/san/fuzz_frames
build/san/sea-driver: $(CORE_SRC) $(LINUX_SRC) $(HDRS)
	@mkdir -p build/san
	$(CC) $(WARN) $(SAN) $(CORE_INC) -Ilinux -o $@ $(CORE_SRC) $(LINUX_SRC) -lm
build/san/fuzz_frames: $(CORE_SRC) test/fuzz_frames.c $(HDRS)
	@mkdir -p build/san
	$(CC) $(WARN) $(SAN) $(CORE_INC) -o $@ $(CORE_SRC) test/fuzz_frames.c -lm

# Cortex-M4F: the core alone (no Linux port) and a link check against newlib with HAL stubs
arm: build/arm/sea_core.elf
build/arm/sea_core.elf: $(CORE_SRC) test/arm_stub.c $(HDRS)
	@mkdir -p build/arm
	$(ARM_CC) $(WARN) $(ARM_FLAGS) $(CORE_INC) -c src/sea_clf.c -o build/arm/sea_clf.o
	$(ARM_CC) $(WARN) $(ARM_FLAGS) $(CORE_INC) -c src/sea_e2e.c -o build/arm/sea_e2e.o
	$(ARM_CC) $(WARN) $(ARM_FLAGS) $(CORE_INC) -c src/sea_driver.c -o build/arm/sea_driver.o
	$(ARM_CC) $(WARN) $(ARM_FLAGS) $(CORE_INC) -c src/sea_app.c -o build/arm/sea_app.o
	$(ARM_CC) $(WARN) $(ARM_FLAGS) $(CORE_INC) -c gen/sea_bench.c -o build/arm/sea_bench.o
	$(ARM_CC) $(WARN) $(ARM_FLAGS) $(CORE_INC) -c test/arm_stub.c -o build/arm/arm_stub.o
	$(ARM_CC) $(ARM_FLAGS) --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections -Wl,-Map=build/arm/sea_core.map \
	  -o $@ build/arm/*.o -lm

regen:
	python3 tools/gen_codec.py
check-gen:
	python3 tools/gen_codec.py --check

clean:
	rm -rf build
