# sparsepose firmware: one entry point for every target and application.
#
#   make -C firmware TARGET=host|mps2-an386 MODEL_DIR=<codegen out> APP=<name> [BUILD=<dir>]
#        [SANITIZE=1] [PORTABLE=1] [SIMD_EMU=1] [NO_ASM=1] [OPT=-O2] [HOST_CC=gcc]
#   PORTABLE=1  plain C kernels (no SIMD);  SIMD_EMU=1  host: the SIMD kernel with emulated intrinsics
#   NO_ASM=1    board: the ACLE-intrinsics inner loop instead of src/sp_mac4_armv7em.S
#   make -C firmware ... run        # build, then run (host binary, or qemu-system-arm for the board)
#
# An application lives in app/<name>/ (APP=tests: tests/) with an app.mk that sets
#   APP_SRCS        sources relative to the app folder
#   APP_PORT_SRCS   optional extra sources relative to firmware/ (e.g. ports/host/link_pty.c)
#   APP_CFLAGS      optional extra compiler flags;  APP_LDLIBS  optional extra libraries
#   APP_NEEDS_MODEL 1 if it links the model (needs MODEL_DIR with sp_model.h), else 0
# Outputs in BUILD: $(APP) (host) or $(APP).elf + .bin + .hex + .map (board), objects, .su files.

TARGET ?= host
APP ?= golden
BUILD ?= build/$(TARGET)-$(APP)
OPT ?= -O2
FW := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))

ifeq ($(APP),tests)
APP_DIR ?= $(FW)/tests
else
APP_DIR ?= $(FW)/app/$(APP)
endif
ifeq ($(wildcard $(APP_DIR)/app.mk),)
$(error APP=$(APP): no $(APP_DIR)/app.mk (applications: $(notdir $(wildcard $(FW)/app/*)) tests))
endif
APP_SRCS :=
APP_PORT_SRCS :=
APP_CFLAGS :=
APP_LDLIBS :=
APP_NEEDS_MODEL := 1
include $(APP_DIR)/app.mk

CORE_SRCS := src/sp_fixed.c src/sp_mlp.c src/sp_nns.c src/sp_print.c
MODEL_SRCS := src/sp_infer.c src/sp_model.c

ifeq ($(APP_NEEDS_MODEL),1)
ifeq ($(strip $(MODEL_DIR)),)
$(error APP=$(APP) needs MODEL_DIR=<folder written by `sparsepose codegen`>)
endif
ifeq ($(wildcard $(MODEL_DIR)/sp_model.h),)
$(error MODEL_DIR=$(MODEL_DIR) has no sp_model.h; run `sparsepose codegen MODEL --out $(MODEL_DIR)`)
endif
LIB_SRCS := $(CORE_SRCS) $(MODEL_SRCS)
MODEL_INC := -I$(abspath $(MODEL_DIR))
else
LIB_SRCS := $(CORE_SRCS)
MODEL_INC :=
endif

WARN := -Wall -Wextra -Werror -Wshadow -Wdouble-promotion -Wundef
COMMON_CFLAGS := -std=c99 $(OPT) -g $(WARN) -I$(FW)/include -I$(FW)/src $(MODEL_INC) -MMD -MP

ifeq ($(TARGET),host)
HOST_CC ?= gcc
CC := $(HOST_CC)
PORT_SRCS := ports/host/port_host.c
CFLAGS := $(COMMON_CFLAGS)
LDFLAGS :=
ifeq ($(SANITIZE),1)
CFLAGS += -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
LDFLAGS += -fsanitize=address,undefined
endif
ifeq ($(SIMD_EMU),1)
CFLAGS += -DSP_EMULATE_SIMD
endif
OUT := $(BUILD)/$(APP)
IMAGES :=
RUN := $(OUT)
else ifeq ($(TARGET),mps2-an386)
CROSS ?= arm-none-eabi-
CC := $(CROSS)gcc
OBJCOPY := $(CROSS)objcopy
PORT_SRCS := ports/mps2-an386/startup.c ports/mps2-an386/port_mps2.c
ifneq ($(NO_ASM),1)
PORT_SRCS += src/sp_mac4_armv7em.S
ASM_DEFS := -DSP_USE_ASM
endif
ARCH := -mcpu=cortex-m4 -mthumb -mfloat-abi=soft
CFLAGS := $(COMMON_CFLAGS) $(ARCH) $(ASM_DEFS) -ffunction-sections -fdata-sections -fstack-usage
LDFLAGS := $(ARCH) -T $(FW)/ports/mps2-an386/mps2_an386.ld -nostartfiles -Wl,--gc-sections \
	-Wl,-Map=$(BUILD)/$(APP).map --specs=nano.specs --specs=nosys.specs
OUT := $(BUILD)/$(APP).elf
IMAGES := $(BUILD)/$(APP).bin $(BUILD)/$(APP).hex
QEMU ?= qemu-system-arm
RUN := $(QEMU) -M mps2-an386 -display none -monitor none -serial stdio \
	-semihosting-config enable=on,target=native -icount shift=0 -kernel $(OUT)
else
$(error TARGET=$(TARGET): use host or mps2-an386)
endif
ifeq ($(PORTABLE),1)
CFLAGS += -DSP_PORTABLE
endif
CFLAGS += $(APP_CFLAGS)

SRCS := $(LIB_SRCS) $(PORT_SRCS) $(APP_PORT_SRCS) $(addprefix $(patsubst $(FW)/%,%,$(APP_DIR))/,$(APP_SRCS))
OBJS := $(addprefix $(BUILD)/obj/,$(patsubst %.S,%.o,$(SRCS:.c=.o)))

.PHONY: all run clean print-run
all: $(OUT) $(IMAGES)

$(BUILD)/obj/%.o: $(FW)/%.c
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -c $< -o $@

$(BUILD)/obj/%.o: $(FW)/%.S
	@mkdir -p $(dir $@)
	$(CC) $(ARCH) -c $< -o $@

$(OUT): $(OBJS)
	@mkdir -p $(dir $@)
	$(CC) $(OBJS) $(LDFLAGS) $(APP_LDLIBS) -o $@

$(BUILD)/$(APP).bin: $(OUT)
	$(OBJCOPY) -O binary $< $@

$(BUILD)/$(APP).hex: $(OUT)
	$(OBJCOPY) -O ihex $< $@

run: all
	$(RUN)

print-run:
	@echo $(RUN)

clean:
	rm -rf $(BUILD)

-include $(OBJS:.o=.d)
