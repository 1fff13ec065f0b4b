/* imagecheck: the model loader (src/sp_image.h) against images in the flash store.
 *
 * Each slot (A, B) that holds an image is expected to hold, after the image at the next multiple of
 * 8 bytes, a block of test vectors: "SPTV", u32 count, count x n_sensors x 4 int16 inputs, then
 * count x 23 x 4 int16 poses (the golden model's). For each such slot it prints
 *   slot S header=R/D load=R/D selftest=R/D load_ticks=T selftest_ticks=T
 *   sig S hash=HEX kind=K n_sensors=N config=C pelvis=P macs=M k_max=K u=NF,NO,K,NP,D0:D1:.. l=...
 *   vectors S count=N mismatches=M
 * (ticks: sp_port_cycles; the calib line first, app/common/sp_calib.h, gives instructions per tick
 * under qemu -icount), then switches A -> B -> factory -> A, checking one vector of each and the factory signature:
 *   switch checks=N failures=F factory_hash=HEX
 * Exit status: the number of failures (load, self-test, vector, switch), at most 100. */
#include <stdint.h>
#include <string.h>

#include "../common/sp_calib.h"
#include "imagecheck.h"
#include "sp_flash.h"
#include "sp_image.h"
#include "sp_port.h"
#include "sp_print.h"

static sp_workspace ws;
static sp_loaded_model models[2];
static const uint8_t *vec[2]; /* the slot's test vectors ("SPTV" block), or NULL */
static uint32_t vec_count[2];
static int16_t pose[SP_NUM_SEGMENTS][4];

static void print_hex(const uint8_t *p, int n)
{
    static const char digits[] = "0123456789abcdef";
    char s[3] = {0, 0, 0};
    for (int i = 0; i < n; i++) {
        s[0] = digits[p[i] >> 4];
        s[1] = digits[p[i] & 15];
        sp_print(s);
    }
}

static void print_rc(const char *key, int rc, int16_t detail)
{
    sp_print(" ");
    sp_print(key);
    sp_print("=");
    sp_print_int(rc);
    sp_print("/");
    sp_print_int(detail);
}

static void print_half(const char *key, const sp_half_signature *h)
{
    sp_print(" ");
    sp_print(key);
    sp_print("=");
    sp_print_uint(h->n_features);
    sp_print(",");
    sp_print_uint(h->n_outputs);
    sp_print(",");
    sp_print_uint(h->k);
    sp_print(",");
    sp_print_uint(h->n_prototypes);
    sp_print(",");
    for (int d = 0; d < h->n_dims; d++) {
        if (d > 0) sp_print(":");
        sp_print_uint(h->dims[d]);
    }
}

static void print_sig(const char *slot, const sp_model_signature *s)
{
    sp_print("sig ");
    sp_print(slot);
    sp_print(" hash=");
    print_hex(s->hash, 32);
    sp_print(" kind=");
    sp_print(s->kind);
    sp_print_kv("kind_id", s->kind_id);
    sp_print_kv("n_sensors", s->n_sensors);
    sp_print(" config=");
    sp_print(s->config);
    sp_print_kv("pelvis", s->pelvis_inclination);
    sp_print_kv("macs", (int32_t)s->macs);
    sp_print_kv("k_max", s->k_max);
    sp_print_kv("n_segments", s->n_segments);
    sp_print_kv("q_frac_bits", s->q_frac_bits);
    sp_print(" segments=");
    for (int i = 0; i < s->n_sensors; i++) {
        if (i > 0) sp_print(",");
        sp_print_uint(s->sensor_segments[i]);
    }
    print_half("u", &s->halves[0]);
    print_half("l", &s->halves[1]);
    sp_print("\n");
}

static uint32_t rd32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

/* vector v of slot i through sp_infer with the active model: 1 if the pose is the expected one */
static int vector_ok(int i, uint32_t v)
{
    const uint8_t ns = models[i].sig.n_sensors;
    const int16_t *in = (const int16_t *)(const void *)(vec[i] + 8) + (uint32_t)ns * 4u * v;
    const uint8_t *want = vec[i] + 8 + 8u * ns * vec_count[i] + 8u * SP_NUM_SEGMENTS * v;
    memset(pose, 0x7f, sizeof pose);
    if (sp_infer((const int16_t(*)[4])in, pose, &ws) != SP_OK) return 0;
    return memcmp(pose, want, sizeof pose) == 0;
}

/* load slot i; returns the failures */
static int check_slot(int i, const char *name, enum sp_flash_region region)
{
    sp_flash_region_info info;
    if (sp_port_flash_region(region, &info) != SP_FLASH_OK) return 0;
    const uint8_t *img = sp_port_flash_map(info.offset);
    if (img == NULL || img[0] == 0xFF) return 0; /* not mapped, or erased: no image */
    int16_t d_hdr = 0, d_load = 0, d_self = 0;
    int rc_self = -1;
    const int rc_hdr = sp_image_check_header(img, info.size, NULL, &d_hdr);
    const uint32_t t0 = sp_port_cycles();
    const int rc_load = sp_image_load(img, info.size, &models[i], &d_load);
    const uint32_t t1 = sp_port_cycles();
    uint32_t t2 = t1;
    if (rc_load == 0) {
        rc_self = sp_image_selftest(&models[i], &ws, &d_self);
        t2 = sp_port_cycles();
    }
    sp_print("slot ");
    sp_print(name);
    print_rc("header", rc_hdr, d_hdr);
    print_rc("load", rc_load, d_load);
    print_rc("selftest", rc_self, d_self);
    sp_print_kv("load_ticks", (int32_t)(t1 - t0));
    sp_print_kv("selftest_ticks", (int32_t)(t2 - t1));
    sp_print("\n");
    if (rc_load != 0) return 1;
    print_sig(name, &models[i].sig);
    int bad = rc_self != 0;
    const uint32_t at = (models[i].image_len + 7u) & ~7u;
    const uint8_t *v = img + at;
    const uint32_t ns = models[i].sig.n_sensors;
    if (at + 8u <= info.size && memcmp(v, "SPTV", 4) == 0) {
        const uint32_t n = rd32(v + 4);
        if (n <= (info.size - at - 8u) / (8u * (ns + SP_NUM_SEGMENTS))) {
            vec[i] = v;
            vec_count[i] = n;
        }
    }
    sp_model_select(&models[i]);
    uint32_t mism = 0;
    for (uint32_t k = 0; k < vec_count[i]; k++) mism += (uint32_t)!vector_ok(i, k);
    sp_model_select(NULL);
    sp_print("vectors ");
    sp_print(name);
    sp_print_kv("count", (int32_t)vec_count[i]);
    sp_print_kv("mismatches", (int32_t)mism);
    sp_print("\n");
    return bad + (mism > 0);
}

int main(int argc, char **argv)
{
    sp_port_init();
    const int host = imagecheck_host(argc, argv, &ws);
    if (host >= 0) {
        sp_port_exit(host);
        return host;
    }
    sp_calib_print();
    const sp_model_signature *factory = sp_model_signature_get();
    print_sig("factory", factory);
    int bad = check_slot(0, "A", SP_FLASH_REGION_SLOT_A) + check_slot(1, "B", SP_FLASH_REGION_SLOT_B);
    /* switch in and out: A, B, factory, A; each time the signature and a pose are the selected's */
    int checks = 0, failures = 0;
    static const int order[4] = {0, 1, -1, 0};
    for (int s = 0; s < 4; s++) {
        const int i = order[s];
        if (i >= 0 && (vec[i] == NULL || vec_count[i] == 0)) continue;
        sp_model_select(i >= 0 ? &models[i] : NULL);
        checks++;
        if (i < 0) {
            failures += sp_model_signature_get() != factory || sp_model_selected() != NULL;
        } else {
            failures += sp_model_signature_get() != &models[i].sig || !vector_ok(i, vec_count[i] - 1u);
        }
    }
    sp_model_select(NULL);
    sp_print("switch");
    sp_print_kv("checks", checks);
    sp_print_kv("failures", failures);
    sp_print(" factory_hash=");
    print_hex(sp_model_signature_get()->hash, 32);
    sp_print("\n");
    bad += failures;
    sp_port_exit(bad > 100 ? 100 : bad);
    return 0;
}
