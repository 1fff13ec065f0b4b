# The generated scheme header, for every application (with or without a model).
#
# $(BUILD)/generated/sp_scheme.h holds the constants of the integer scheme (Q formats, clamp limits,
# rounding terms, input checks, sp_infer error codes, the eq. 1 angle table's parameters) and the
# INFO field offsets. It is written from their one definition, sparsepose/core/quantisation.py (and
# host/protocol.py's INFO_FIELDS), by `python3 -m sparsepose.codegen.scheme`; hand-written C includes
# it and never spells those numbers. `sparsepose codegen` writes the same header into a model folder.
#
# Included by the Makefile after OBJS is defined; sets SCHEME_DIR (add it to the include path) and
# makes every object wait for the header (order-only: the -MMD dependency files track changes).

PYTHON ?= python3
ROOT_DIR := $(abspath $(FW)/..)
SCHEME_DIR := $(BUILD)/generated
SCHEME_H := $(SCHEME_DIR)/sp_scheme.h
SCHEME_INPUTS := $(ROOT_DIR)/sparsepose/core/quantisation.py $(ROOT_DIR)/sparsepose/core/body.py \
	$(ROOT_DIR)/host/protocol.py $(ROOT_DIR)/codegen/scheme.py $(ROOT_DIR)/codegen/templates/sp_scheme.h.j2

$(SCHEME_H): $(SCHEME_INPUTS)
	@mkdir -p $(dir $@)
	$(PYTHON) -m sparsepose.codegen.scheme --out $@

$(OBJS): | $(SCHEME_H)
