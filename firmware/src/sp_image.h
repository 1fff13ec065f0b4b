/* The model loader: run a model straight out of a memory-mapped model image (codegen/image.py,
 * docs/hub.md "Model image" and "Loader").
 *
 * An image is a 256-byte header and a payload of 8-byte aligned sections (u16 tag, u16 half,
 * u32 length, data). The loader never copies weights or prototypes: sp_image_load checks every
 * section against the counts the image itself declares and against this firmware's workspace, and
 * fills RAM-side descriptors (sp_loaded_model) whose pointers point into the image. A malformed
 * image is refused with the SP_PERR_* code of docs/protocol.md 3.12 and a detail; it is never read
 * out of bounds, and a model that passes is one the kernels run without integer overflow (the bounds
 * codegen proves for its own models are checked again here, because an image is data from a link).
 *
 * The compiled-in model (sp_model.c) is the factory model; sp_model_select switches between it and
 * a loaded image. Flash cost and cycles: docs/hub.md "Loader". */
#ifndef SP_IMAGE_H
#define SP_IMAGE_H

#include <stdint.h>

#include "sp_infer.h"
#include "sp_protocol.h" /* SP_PERR_IMAGE_* */
#include "sp_types.h"

#ifdef __cplusplus
extern "C" {
#endif

#define SP_IMAGE_HEADER_SIZE    256u
#define SP_IMAGE_FORMAT_VERSION 1u
#define SP_IMAGE_ABI_VERSION    1u /* descriptor layout of sp_types.h + the integer scheme */
#define SP_IMAGE_FLAG_SIGNED    1u
#define SP_IMAGE_MAX_LAYERS     7 /* per half: INFO carries at most SP_INFO_MAX_DIMS = 8 widths */

/* Kinds whose kernels this build links: sp_infer.c calls both the MLP and the NNS kernels (and the
 * combination rule), so all three are always linked; a kind still needs a workspace big enough for it
 * (IMAGE_TOO_BIG 2). */
#ifndef SP_IMAGE_KINDS
#define SP_IMAGE_KINDS ((1u << SP_KIND_MLP) | (1u << SP_KIND_NNS) | (1u << SP_KIND_MLP_NNS))
#endif

/* The header fields (codegen/image.py's table). Pointers point into the header bytes given. */
typedef struct {
    uint16_t format_version, header_size;
    uint8_t kind, abi, flags;
    char core[17], board[17]; /* NUL-terminated copies */
    uint32_t payload_len;
    uint16_t n_sections, n_selftest;
    uint8_t hash[32];              /* the model's SHA-256 content hash */
    const uint8_t *payload_sha512; /* 64 bytes, header offset 88 */
    const uint8_t *signature;      /* 64 bytes, header offset 152 (Ed25519 over bytes 0..151) */
} sp_image_header;

/* A model loaded from an image: the RAM-side descriptors sp_infer and INFO read (the caller owns
 * it, statically; it must stay valid, and the image mapped, while selected). */
typedef struct {
    sp_image_header header;
    sp_model_desc desc;
    sp_half_desc halves[2];
    sp_dense_layer layers[2][SP_IMAGE_MAX_LAYERS];
    sp_model_signature sig;
    uint16_t dims[2][SP_IMAGE_MAX_LAYERS + 1];
    const uint8_t *image; /* the image (header first) */
    uint32_t image_len;   /* SP_IMAGE_HEADER_SIZE + payload_len */
    uint16_t n_selftest;
    const int16_t *selftest_in;  /* n_selftest x n_sensors x 4, Q14 */
    const int16_t *selftest_out; /* n_selftest x SP_NUM_SEGMENTS x 4, Q14 */
    uint16_t alpha_q14;          /* SP_KIND_MLP_NNS: the COMBINE section's weight (sp_model_alpha_get) */
} sp_loaded_model;

/* BEGIN-time checks of a 256-byte header, in the order of docs/protocol.md 3.12: IMAGE_HEADER (25:
 * magic 1, header size 2, flags or reserved bytes 3, no sections or self-test vectors 4),
 * IMAGE_VERSION (26, detail: the supported version), IMAGE_KIND (27, detail: the image's kind),
 * IMAGE_ABI (28, detail: this firmware's ABI version), IMAGE_TARGET (29: core 1, board 2; "any" /
 * "" match every core / board), IMAGE_TOO_BIG (30, detail 1: header + payload > slot_size).
 * Returns 0 and fills *out (may be NULL), or the SP_PERR_* code with *detail set (detail may be
 * NULL). Does not look at the signed flag (IMAGE_UNSIGNED is the update engine's, it knows the key). */
int sp_image_check_header(const uint8_t hdr[256], uint32_t slot_size, sp_image_header *out, int16_t *detail);

/* COMMIT-time: check the header again (sp_image_check_header with slot_size = len), then parse and
 * cross-check every section of the image (len: the bytes mapped, >= header + payload), build the
 * descriptors and the INFO signature in *m, pointing into the image. Returns 0, or
 * SP_PERR_IMAGE_SECTIONS (detail: the index of the offending section, n_sections for one that is
 * missing), or SP_PERR_IMAGE_TOO_BIG detail 2 (the model does not fit this firmware's workspace
 * SP_WS_ACT_LEN / SP_MAX_INPUTS / SP_MAX_OUTPUTS / SP_K_MAX / SP_MAX_PROTOS / SP_WS_HIST_LEN or
 * SP_IMAGE_MAX_LAYERS), or a header code. image must be 8-byte aligned (else IMAGE_SECTIONS 0).
 * *m is cleared first, so it must not be the selected model (load into the other slot's). */
int sp_image_load(const uint8_t *image, uint32_t len, sp_loaded_model *m, int16_t *detail);

/* Run the image's self-test vectors through sp_infer with m active (the selection is restored
 * afterwards) and compare the poses bit for bit. Returns 0 or SP_PERR_IMAGE_SELFTEST (detail: the
 * first failing vector's index). */
int sp_image_selftest(const sp_loaded_model *m, sp_workspace *ws, int16_t *detail);

/* Make m the model sp_infer / sp_model_desc_get / sp_model_signature_get use; NULL = the factory
 * (compiled-in) model. */
void sp_model_select(const sp_loaded_model *m);
/* The loaded model in use, NULL when the factory model is. */
const sp_loaded_model *sp_model_selected(void);

#ifdef __cplusplus
}
#endif
#endif /* SP_IMAGE_H */
