/* libFuzzer: arbitrary bytes as a model image. The input is copied into a heap block of exactly its
 * size at an 8-byte aligned address (ASan then reports any read past it), checked, loaded, and,
 * when it loads, self-tested with the loaded model selected. Invariants: no crash, no sanitizer
 * report; a load that fails leaves the factory model selected; a load that passes gives a
 * signature with the image's hash and sizes the workspace holds. Seeds: codegen model images. */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "sp_image.h"

static sp_workspace ws;
static sp_loaded_model m;

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (size > 1u << 20) return 0;
    uint8_t *img = malloc(size + (size == 0)); /* malloc: 16-byte aligned */
    if (img == NULL) return 0;
    memcpy(img, data, size);
    int16_t detail = 0;
    const sp_model_signature *factory = sp_model_signature_get();
    if (size >= SP_IMAGE_HEADER_SIZE) (void)sp_image_check_header(img, 256u * 1024u, NULL, &detail);
    const int rc = sp_image_load(img, (uint32_t)size, &m, &detail);
    if (rc == 0) {
        if (memcmp(m.sig.hash, img + 56, 32) != 0 || m.sig.n_sensors == 0 || m.sig.n_sensors > SP_NUM_SEGMENTS) abort();
        (void)sp_image_selftest(&m, &ws, &detail);
    }
    if (sp_model_signature_get() != factory || sp_model_selected() != NULL) abort();
    free(img);
    return 0;
}
