# The update part (sources.mk UPDATE: the model update engine and its Ed25519 verifier) for an app
# that links it (included by its app.mk, after APP_PARTS).
#
#   make ... PUBKEY=path/KEY.pub   builds that public key in: $(BUILD)/sp_pubkey.h, its 32 raw bytes,
#                                  from the PEM through sparsepose.core.keys.public_key_c_header
#                                  (`python3 -m sparsepose.codegen.pubkey`). Without PUBKEY the device
#                                  has no key and refuses every MODEL_COMMIT (IMAGE_SIGNATURE 2).
#
# The verifier is SUPERCOP's ref sources, fetched by third_party/fetch.sh (pinned by version and
# sha256, never copied into the repository) on first use. They build under the firmware's warnings
# with one exception, -Wno-sign-compare, which is set on their objects only.

ifneq ($(filter UPDATE,$(APP_PARTS)),)
ED25519_FILES := $(addprefix $(FW)/,$(SP_ED25519_SRCS))
$(ED25519_FILES) &:
	sh $(FW)/third_party/fetch.sh >/dev/null

$(BUILD)/obj/$(ED25519_REF)/%.o: CFLAGS += -Wno-sign-compare

PUBKEY_H := $(BUILD)/sp_pubkey.h
$(BUILD)/obj/src/sp_update.o $(BUILD)/obj/src/sp_sig.o: CFLAGS += -I$(FW)/$(ED25519_REF) -I$(BUILD)
$(BUILD)/obj/src/sp_update.o: | $(PUBKEY_H)
# their headers (sha512.h, ...) come with the fetch: a fresh checkout must fetch before compiling them
$(BUILD)/obj/src/sp_update.o $(BUILD)/obj/src/sp_sig.o: | $(ED25519_FILES)

# rewritten only when its text changes (a new key, or PUBKEY dropped), so it is checked every build
.PHONY: sp-pubkey-check
$(PUBKEY_H): sp-pubkey-check
	@mkdir -p $(dir $@)
	$(PYTHON) -m sparsepose.codegen.pubkey $(if $(PUBKEY),--key $(abspath $(PUBKEY)),--none) --out $@
endif
