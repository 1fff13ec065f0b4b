# sparsepose firmware: the one build definition, for every board and application.
#
#   make -C firmware TARGET=<board> APP=<app> [MODEL_DIR=<codegen out>] [BUILD=<dir>]
#        [SANITIZE=1] [PORTABLE=1] [SIMD_EMU=1] [NO_ASM=1] [OPT=-O2] [HOST_CC=gcc] [WORKSPACE_MIN="K=N ..."]
#   PORTABLE=1  plain C kernels (no SIMD);  SIMD_EMU=1  host: the SIMD kernel with emulated intrinsics
#   NO_ASM=1    board: the ACLE-intrinsics inner loop instead of the ISA's hand-written one
#   make -C firmware ... run            build, then run it (host binary, or the board's emulator through
#                                       `python3 -m sparsepose.codegen.build run`, the one qemu command line)
#   make -C firmware TARGET=<board> board-info   the board description as one JSON line (read by Python)
#
# A board is a port folder with ONE description file, ports/<board>/board.mk (plain NAME := value
# lines, see ports/host/board.mk and ports/mps2-an386/board.mk for the fields). Boards: the folders
# of ports/ that have a board.mk. Adding one needs no edit here or in any app.
#
# An application is a folder with an app.mk: APP=<name> for app/<name>/, or APP=<folder> relative to
# firmware/ (APP=tests, APP=fuzz/device, ...). app.mk sets
#   APP_SRCS    its sources, relative to its folder
#   APP_PARTS   the library parts it links (sources.mk: KERNEL MODEL PROTOCOL DEVICE LINK); MODEL
#               needs MODEL_DIR with the generated sp_model.h
#   APP_KIND    program (default) or shared: host boards only, -fPIC -shared, output lib$(APP).so
#   APP_CFLAGS, APP_LDLIBS   optional extra compiler flags and libraries
# Outputs in BUILD: $(APP) / lib$(APP).so (host) or $(APP).elf + .bin + .hex + .map (board), the
# objects and (board) the -fstack-usage .su files.

TARGET ?= host
APP ?= golden
OPT ?= -O2
PYTHON ?= python3
FW := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))
comma := ,

include $(FW)/sources.mk

# ------------------------------------------------------------------------------------ the board
BOARDS := $(sort $(patsubst $(FW)/ports/%/board.mk,%,$(wildcard $(FW)/ports/*/board.mk)))
ifeq ($(wildcard $(FW)/ports/$(TARGET)/board.mk),)
$(error TARGET=$(TARGET): no ports/$(TARGET)/board.mk (boards: $(BOARDS)))
endif
BOARD_NAME := $(TARGET)
include $(FW)/ports/$(TARGET)/board.mk
ifeq ($(filter host cross,$(BOARD_KIND)),)
$(error ports/$(TARGET)/board.mk: BOARD_KIND must be host or cross, not '$(BOARD_KIND)')
endif

# The fields Python reads (codegen/build.py board_info): one JSON object on one line.
BOARD_INFO_FIELDS := DESCRIPTION KIND CORE ISA CPU_FLAGS FLOAT_ABI FPU CYCLE_UNIT CPU_HZ FLASH_ORIGIN FLASH_SIZE \
	RAM_ORIGIN RAM_SIZE STACK_SIZE LDSCRIPT LINKS UART QEMU_MACHINE QEMU_ARGS PROBE_TARGET
json_str = "$(subst ",\",$(strip $(1)))"
BOARD_INFO_JSON := {"NAME": $(call json_str,$(BOARD_NAME))$(foreach f,$(BOARD_INFO_FIELDS),$(comma) "$(f)": \
	$(call json_str,$(BOARD_$(f))))}

INFO_GOALS := board-info boards
ifneq ($(MAKECMDGOALS),)
ifeq ($(filter-out $(INFO_GOALS),$(MAKECMDGOALS)),)
INFO_ONLY := 1
endif
endif

.DEFAULT_GOAL := all
.PHONY: all run clean print-run board-info boards
board-info:
	$(info $(BOARD_INFO_JSON))
	@:

boards:
	$(info $(BOARDS))
	@:

ifneq ($(INFO_ONLY),1)
# ------------------------------------------------------------------------------------ the app
APP_NAME := $(notdir $(APP))
APP_DIR ?= $(patsubst %/app.mk,%,$(firstword $(wildcard $(FW)/app/$(APP)/app.mk $(FW)/$(APP)/app.mk)))
ifeq ($(wildcard $(APP_DIR)/app.mk),)
$(error APP=$(APP): no app/$(APP)/app.mk nor $(APP)/app.mk (applications: $(notdir $(wildcard $(FW)/app/*)) \
	tests fuzz/frame fuzz/device fuzz/codec_shim))
endif
BUILD ?= build/$(TARGET)-$(subst /,-,$(APP))
APP_SRCS :=
APP_PARTS :=
APP_KIND := program
APP_CFLAGS :=
APP_LDLIBS :=
include $(APP_DIR)/app.mk

ifneq ($(filter-out $(SP_PARTS),$(APP_PARTS)),)
$(error $(APP_DIR)/app.mk: unknown APP_PARTS $(filter-out $(SP_PARTS),$(APP_PARTS)) (parts: $(SP_PARTS)))
endif
ifeq ($(filter program shared,$(APP_KIND)),)
$(error $(APP_DIR)/app.mk: APP_KIND must be program or shared, not '$(APP_KIND)')
endif
ifeq ($(APP_KIND)-$(BOARD_KIND),shared-cross)
$(error APP=$(APP) is a shared library: host boards only (TARGET=host))
endif
has_part = $(filter $(1),$(APP_PARTS))

ifneq ($(call has_part,MODEL),)
ifeq ($(strip $(MODEL_DIR)),)
$(error APP=$(APP) needs MODEL_DIR=<folder written by `sparsepose codegen`>)
endif
ifeq ($(wildcard $(MODEL_DIR)/sp_model.h),)
$(error MODEL_DIR=$(MODEL_DIR) has no sp_model.h; run `sparsepose codegen MODEL --out $(MODEL_DIR)`)
endif
MODEL_INC := -I$(abspath $(MODEL_DIR))
endif

LIB_SRCS := $(foreach p,$(SP_PARTS),$(if $(call has_part,$(p)),$(SP_$(p)_SRCS)))
ifneq ($(call has_part,KERNEL),)
ifneq ($(NO_ASM),1)
ifneq ($(SP_KERNEL_ASM_$(BOARD_ISA)),)
LIB_SRCS += $(SP_KERNEL_ASM_$(BOARD_ISA))
ASM_DEFS := -DSP_USE_ASM
endif
endif
endif

# ------------------------------------------------------------------------------------ flags
WARN := -Wall -Wextra -Werror -Wshadow -Wdouble-promotion -Wundef
# Board facts for the C code (sp_port.h documents them): no app tests which board it is built for.
BOARD_DEFS := -DSP_BOARD_NAME='"$(BOARD_NAME)"' -DSP_BOARD_CORE='"$(BOARD_CORE)"' -DSP_BOARD_CPU_HZ=$(BOARD_CPU_HZ)u \
	-DSP_BOARD_CYCLES_US=$(if $(filter us,$(BOARD_CYCLE_UNIT)),1,0) -DSP_BOARD_FPU=$(if $(BOARD_FPU),1,0)
# the board's own folders (its port headers, e.g. ports/cortex-m/cortex_m.h) are on the include path
BOARD_INC := $(addprefix -I$(FW)/,$(patsubst %/,%,$(sort $(dir $(BOARD_SRCS) $(BOARD_LINK_SRCS)))))
COMMON_CFLAGS := -std=c99 $(OPT) -g $(WARN) -I$(FW)/include -I$(FW)/src $(MODEL_INC) $(BOARD_DEFS) $(BOARD_CFLAGS) \
	$(BOARD_INC) -MMD -MP
# WORKSPACE_MIN="ACT_LEN=256 MAX_PROTOS=1024 ...": a workspace at least that large (sp_infer.h), for
# models loaded from images (src/sp_image.h)
COMMON_CFLAGS += $(foreach d,$(WORKSPACE_MIN),-DSP_WS_MIN_$(d))

ifeq ($(BOARD_KIND),host)
HOST_CC ?= gcc
CC := $(HOST_CC)
CFLAGS := $(COMMON_CFLAGS)
ASFLAGS :=
LDFLAGS :=
ifeq ($(SANITIZE),1)
CFLAGS += -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
LDFLAGS += -fsanitize=address,undefined
endif
ifeq ($(SIMD_EMU),1)
CFLAGS += -DSP_EMULATE_SIMD
endif
ifeq ($(APP_KIND),shared)
CFLAGS += -fPIC
LDFLAGS += -shared
OUT := $(BUILD)/lib$(APP_NAME).so
else
OUT := $(BUILD)/$(APP_NAME)
endif
IMAGES :=
RUN := $(OUT)
else
CROSS ?= arm-none-eabi-
CC := $(CROSS)gcc
OBJCOPY := $(CROSS)objcopy
ARCH := $(BOARD_CPU_FLAGS) -mfloat-abi=$(BOARD_FLOAT_ABI)
ASFLAGS := $(ARCH)
CFLAGS := $(COMMON_CFLAGS) $(ARCH) $(ASM_DEFS) -ffunction-sections -fdata-sections -fstack-usage
BOARD_LDSCRIPT ?= ports/cortex-m/cortex_m.ld
MEMORY_MAP := -Wl,--defsym=__sp_flash_origin=$(BOARD_FLASH_ORIGIN),--defsym=__sp_flash_size=$(BOARD_FLASH_SIZE) \
	-Wl,--defsym=__sp_ram_origin=$(BOARD_RAM_ORIGIN),--defsym=__sp_ram_size=$(BOARD_RAM_SIZE) \
	$(if $(BOARD_STACK_SIZE),-Wl$(comma)--defsym=STACK_SIZE=$(BOARD_STACK_SIZE))
LDFLAGS := $(ARCH) -T $(FW)/$(BOARD_LDSCRIPT) $(MEMORY_MAP) -nostartfiles -Wl,--gc-sections \
	-Wl,-Map=$(BUILD)/$(APP_NAME).map --specs=nano.specs --specs=nosys.specs
OUT := $(BUILD)/$(APP_NAME).elf
IMAGES := $(BUILD)/$(APP_NAME).bin $(BUILD)/$(APP_NAME).hex
RUN := $(PYTHON) -m sparsepose.codegen.build run --target $(TARGET) $(OUT)
endif
ifeq ($(PORTABLE),1)
CFLAGS += -DSP_PORTABLE
endif
CFLAGS += $(APP_CFLAGS)

SRCS := $(LIB_SRCS) $(BOARD_SRCS) $(addprefix $(patsubst $(FW)/%,%,$(APP_DIR))/,$(APP_SRCS))
OBJS := $(addprefix $(BUILD)/obj/,$(patsubst %.S,%.o,$(SRCS:.c=.o)))

# ---- scheme: generated scheme header (owned by the scheme engineer) ----
# sp_scheme.h from sparsepose/core/quantisation.py (firmware/scheme.mk); needs OBJS. The generated
# folder comes first so that a model folder's copy of the header never shadows it.
include $(FW)/scheme.mk
CFLAGS := -I$(SCHEME_DIR) $(CFLAGS)
# ---- end scheme ----

all: $(OUT) $(IMAGES)

$(BUILD)/obj/%.o: $(FW)/%.c
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -c $< -o $@

# assembly goes through the C preprocessor with the same include paths and defines (sp_scheme.h)
$(BUILD)/obj/%.o: $(FW)/%.S
	@mkdir -p $(dir $@)
	$(CC) $(ASFLAGS) $(filter -I% -D%,$(CFLAGS)) -MMD -MP -c $< -o $@

$(OUT): $(OBJS)
	@mkdir -p $(dir $@)
	$(CC) $(OBJS) $(LDFLAGS) $(APP_LDLIBS) -o $@

$(BUILD)/$(APP_NAME).bin: $(OUT)
	$(OBJCOPY) -O binary $< $@

$(BUILD)/$(APP_NAME).hex: $(OUT)
	$(OBJCOPY) -O ihex $< $@

run: all
	$(RUN)

print-run:
	@echo $(RUN)

clean:
	rm -rf $(BUILD)

-include $(OBJS:.o=.d)
endif
