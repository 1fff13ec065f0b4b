/* Unit tests of the fixed-point kernels, on host (also with emulated SIMD and sanitizers) and on
 * the Cortex-M4 under qemu. The SIMD layer kernel must equal the portable one bit for bit. */
#include <stdint.h>
#include <string.h>

#include "sp_arccos.h"
#include "sp_fixed.h"
#include "sp_kernels.h"
#include "sp_port.h"
#include "sp_test.h"

static uint32_t rng_state = 0x12345678u;
static uint32_t rnd(void)
{ /* xorshift32 */
    uint32_t x = rng_state;
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    return rng_state = x;
}
static int32_t rnd_range(int32_t lo, int32_t hi) { return lo + (int32_t)(rnd() % (uint32_t)(hi - lo + 1)); }

static void test_isqrt(void)
{
    CHECK(sp_isqrt32(0) == 0 && sp_isqrt32(1) == 1 && sp_isqrt32(3) == 1 && sp_isqrt32(4) == 2);
    CHECK(sp_isqrt32(UINT32_MAX) == 65535u);
    for (int i = 0; i < 20000; i++) {
        const uint32_t n = i < 10000 ? (uint32_t)i : rnd();
        const uint32_t r = sp_isqrt32(n);
        CHECK((uint64_t)r * r <= n && ((uint64_t)r + 1) * (r + 1) > n);
    }
    for (int i = 0; i < 5000; i++) {
        const uint64_t n = ((uint64_t)rnd() << 28) ^ rnd();
        const uint64_t r = sp_isqrt64(n);
        CHECK(r * r <= n && (r + 1) * (r + 1) > n);
    }
}

static void test_qmul(void)
{
    const int16_t id[4] = {SP_Q_ONE, 0, 0, 0};
    int16_t q[4] = {11585, 11585, 0, 0}, out[4];
    sp_qmul(id, q, out);
    CHECK(memcmp(out, q, sizeof out) == 0);
    sp_qmul(q, q, out); /* 90 deg about x twice: 180 deg about x */
    CHECK(out[0] >= -1 && out[0] <= 1 && out[1] >= 16382 && out[2] == 0 && out[3] == 0);
    sp_qmul_conj(q, q, out); /* q* q = identity */
    CHECK(out[0] >= 16382 && out[1] == 0);
    const int16_t big[4] = {32767, 32767, 32767, 32767};
    sp_qmul(big, big, out); /* saturates instead of wrapping */
    CHECK(out[0] == INT16_MIN && out[1] == INT16_MAX);
    int16_t neg[4] = {-5, 1, 2, 3};
    sp_canonical(neg);
    CHECK(neg[0] == 5 && neg[1] == -1);
}

static void test_normalize(void)
{
    const int16_t zero[4] = {0, 0, 0, 0};
    int16_t out[4];
    sp_normalize(zero, out);
    CHECK(out[0] == SP_Q_ONE && out[1] == 0 && out[2] == 0 && out[3] == 0);
    for (int i = 0; i < 2000; i++) {
        int16_t y[4];
        for (int c = 0; c < 4; c++) y[c] = (int16_t)rnd_range(INT16_MIN, INT16_MAX);
        sp_normalize(y, out);
        int64_t n2 = 0;
        for (int c = 0; c < 4; c++) n2 += (int64_t)out[c] * out[c];
        /* unit within the Q14 rounding (4 components, each within 1 + relative norm error) */
        CHECK(n2 > SP_PRODUCT_ONE - (1 << 18) && n2 < SP_PRODUCT_ONE + (1 << 18));
        for (int c = 0; c < 4; c++) CHECK((out[c] >= 0) == (y[c] >= 0) || out[c] == 0);
    }
}

static void test_inclination(void)
{
    const int16_t id[4] = {SP_Q_ONE, 0, 0, 0};
    int16_t out[4];
    sp_inclination(id, out);
    CHECK(out[0] == SP_Q_ONE && out[1] == 0 && out[2] == 0 && out[3] == 0);
    const int16_t yaw90[4] = {11585, 0, 0, 11585}; /* pure heading: inclination = identity */
    sp_inclination(yaw90, out);
    CHECK(out[0] >= 16380 && out[3] >= -4 && out[3] <= 4);
    const int16_t roll[4] = {15137, 6270, 0, 0}; /* 45 deg about x: no heading, unchanged */
    sp_inclination(roll, out);
    CHECK(out[0] >= 15135 && out[0] <= 15139 && out[1] >= 6268 && out[1] <= 6272 && out[3] == 0);
}

enum { N_IN = 37, N_OUT = 22, IN_PAD = 40, OUT_PAD = 24 };
static int8_t w_plain[N_OUT][N_IN];
static int8_t w_inter[OUT_PAD * IN_PAD] __attribute__((aligned(4)));
static int32_t bias[OUT_PAD], mult[OUT_PAD];
static uint8_t shift[OUT_PAD];
static int16_t x_in[IN_PAD] __attribute__((aligned(4)));
static int16_t y_a[OUT_PAD] __attribute__((aligned(4))), y_b[OUT_PAD] __attribute__((aligned(4)));
static int32_t acc_a[OUT_PAD], acc_b[OUT_PAD];

static void make_layer(sp_dense_layer *L, int hidden, int small_shifts)
{
    memset(w_inter, 0, sizeof w_inter);
    for (int o = 0; o < OUT_PAD; o++) {
        bias[o] = o < N_OUT ? rnd_range(-200000, 200000) : 0;
        mult[o] = (int32_t)((1u << 30) + (rnd() & 0x3fffffffu));
        shift[o] = (uint8_t)(small_shifts ? rnd_range(20, 45) : rnd_range(33, 45));
    }
    for (int o = 0; o < N_OUT; o++)
        for (int i = 0; i < N_IN; i++) w_plain[o][i] = (int8_t)rnd_range(-127, 127);
    /* the codegen layout: group of 4 rows, chunk of 4 inputs, row, bytes (w0, w2, w1, w3) */
    static const int perm[4] = {0, 2, 1, 3};
    for (int o = 0; o < N_OUT; o++)
        for (int i = 0; i < N_IN; i++) {
            const int g = o / 4, r = o % 4, c = i / 4, j = i % 4;
            int b = 0;
            for (int k = 0; k < 4; k++)
                if (perm[k] == j) b = k;
            w_inter[((g * (IN_PAD / 4) + c) * 4 + r) * 4 + b] = w_plain[o][i];
        }
    for (int i = 0; i < IN_PAD; i++) x_in[i] = i < N_IN ? (int16_t)rnd_range(SP_ACT_MIN, SP_ACT_MAX) : 0;
    uint8_t mn = 255;
    for (int o = 0; o < OUT_PAD; o++) mn = shift[o] < mn ? shift[o] : mn;
    const sp_dense_layer l = {N_IN, N_OUT, IN_PAD, OUT_PAD, w_inter, bias, mult, shift, (uint8_t)hidden, mn};
    *L = l;
}

static int16_t reference_output(int o, int hidden)
{
    int64_t acc = bias[o];
    for (int i = 0; i < N_IN; i++) acc += (int64_t)x_in[i] * w_plain[o][i];
    const int64_t y = ((int64_t)acc * mult[o] + ((int64_t)1 << (shift[o] - 1))) >> shift[o];
    const int64_t lo = hidden ? SP_ACT_MIN : INT16_MIN, hi = hidden ? SP_ACT_MAX : INT16_MAX;
    return (int16_t)(y < lo ? lo : (y > hi ? hi : y));
}

static void test_dense(void)
{
    for (int rep = 0; rep < 40; rep++) {
        sp_dense_layer L;
        make_layer(&L, rep & 1, rep % 4 >= 2);
        sp_dense_portable(&L, x_in, y_a, acc_a);
        for (int o = 0; o < N_OUT; o++) CHECK(y_a[o] == reference_output(o, rep & 1));
        sp_dense(&L, x_in, y_b, acc_b);
        CHECK(memcmp(y_a, y_b, sizeof y_a) == 0);
#if SP_HAVE_SIMD
        memset(y_b, 0, sizeof y_b);
        sp_dense_simd(&L, x_in, y_b, acc_b);
        CHECK(memcmp(y_a, y_b, sizeof y_a) == 0);
#endif
    }
}

static void test_dense_extremes(void)
{
    /* the requantisation at the corners of its range, through sp_dense (weights zero, so the
     * accumulator is the bias): accumulator halves 0, 0x7fff, 0x8000, 0xffff and values next to
     * +-2^31, multipliers at both ends of [2^30, 2^31) (the fused kernels: ARMv6-M's 16-bit partial
     * products, ARMv7E-M's SMMUL) */
    static const int32_t accs[] = {INT32_MIN,
                                   INT32_MIN + 1,
                                   -65536,
                                   -65535,
                                   -32769,
                                   -1,
                                   0,
                                   1,
                                   32767,
                                   0x8000,
                                   65535,
                                   65536,
                                   0x7fff,
                                   0x7fff0000,
                                   (int32_t)0x8000ffffu,
                                   0x7fffffff,
                                   0x1234ffff,
                                   -0x1234ffff};
    static const int32_t mults[] = {1 << 30, (1 << 30) + 1, 0x5a827999, 0x7fff0000, 0x7ffffffe, 0x7fffffff};
    static const uint8_t shifts[] = {33, 34, 47, 62};
    const int n_acc = (int)(sizeof accs / sizeof accs[0]), n_mult = (int)(sizeof mults / sizeof mults[0]);
    const int n_shift = (int)(sizeof shifts / sizeof shifts[0]), total = n_acc * n_mult * n_shift;
    memset(w_inter, 0, sizeof w_inter);
    memset(w_plain, 0, sizeof w_plain);
    for (int i = 0; i < IN_PAD; i++) x_in[i] = i < N_IN ? (int16_t)rnd_range(SP_ACT_MIN, SP_ACT_MAX) : 0;
    for (int hidden = 0; hidden < 2; hidden++) {
        for (int first = 0; first < total; first += N_OUT) {
            for (int o = 0; o < OUT_PAD; o++) {
                const int c = (first + o) % total;
                bias[o] = accs[c % n_acc];
                mult[o] = mults[(c / n_acc) % n_mult];
                shift[o] = shifts[c / (n_acc * n_mult)];
            }
            const sp_dense_layer L = {N_IN, N_OUT, IN_PAD, OUT_PAD, w_inter, bias, mult, shift, (uint8_t)hidden, 33};
            sp_dense(&L, x_in, y_b, acc_b);
            for (int o = 0; o < N_OUT; o++) CHECK(y_b[o] == reference_output(o, hidden));
        }
    }
}

static void test_requant(void)
{
    /* the high-word fast path equals the exact 64-bit formula */
    for (int i = 0; i < 20000; i++) {
        const int32_t acc = (int32_t)rnd();
        const int32_t m = (int32_t)((1u << 30) + (rnd() & 0x3fffffffu));
        const uint8_t n = (uint8_t)rnd_range(33, 62);
        const int64_t exact = ((int64_t)acc * m + ((int64_t)1 << (n - 1))) >> n;
        const int32_t fast = (((int32_t)(((int64_t)acc * m) >> 32) >> (n - 33)) + 1) >> 1;
        CHECK(exact == fast);
        const int16_t y = sp_requant(acc, m, n, 0);
        CHECK(y == (exact > INT16_MAX ? INT16_MAX : (exact < INT16_MIN ? INT16_MIN : exact)));
    }
}

enum { NP = 300, NF = 3 };
static int16_t protos[NP * NF * 4] __attribute__((aligned(4)));
static int32_t dist[NP];
static uint16_t hist[SP_NNS_HIST_BINS], sel[NP], wts[NP];
static uint16_t table[SP_ANGLE_TABLE_LEN];

static void test_nns_select(void)
{
    /* a monotone stand-in table (not the real arccos): selection only needs an order */
    for (int i = 0; i < SP_ANGLE_TABLE_LEN; i++) table[i] = (uint16_t)(i * 50);
    int16_t x[NF * 4] __attribute__((aligned(4)));
    for (int i = 0; i < NF * 4; i++) x[i] = (int16_t)rnd_range(-SP_Q_ONE, SP_Q_ONE);
    for (int i = 0; i < NP * NF * 4; i++)
        protos[i] = (int16_t)((rnd() & 7) * (SP_Q_ONE / 8) - SP_Q_ONE / 2); /* many ties */
    for (int k = 1; k <= NP; k += 37) {
        int32_t dmax;
        uint16_t nearest;
        const int n = sp_nns_select(x, NF, protos, NP, (uint16_t)k, table, dist, hist, sel, &dmax, &nearest);
        CHECK(n == k);
        /* reference: stable order by (distance, index) */
        int taken = 0;
        for (int p = 0; p < NP; p++) {
            int rank = 0;
            for (int q = 0; q < NP; q++) rank += dist[q] < dist[p] || (dist[q] == dist[p] && q < p);
            const int in_sel = rank < k;
            int found = 0;
            for (int l = 0; l < n; l++) found |= sel[l] == p;
            CHECK(found == in_sel);
            if (rank == k - 1) CHECK(dist[p] == dmax);
            if (rank == 0) CHECK(nearest == p);
            taken += in_sel;
        }
        CHECK(taken == k);
        sp_nns_weights(dist, sel, (uint16_t)n, dmax, wts);
        uint32_t sum = 0;
        for (int l = 0; l < n; l++) sum += wts[l];
        CHECK(sum <= 32768u + (uint32_t)n && (sum + (uint32_t)n >= 32768u || sum == 0));
    }
}

static void test_angle_lookup(void)
{
    /* the angle lookup is monotone and exact at the knots */
    for (int i = 0; i < SP_ANGLE_TABLE_LEN; i++) table[i] = (uint16_t)i;
    CHECK(sp_angle_q13((uint32_t)SP_PRODUCT_ONE, table) == 0);
    CHECK(sp_angle_q13((uint32_t)SP_PRODUCT_ONE - 5u, table) == 5);
    int32_t prev = 1 << 30;
    for (uint32_t d = 0; d <= (uint32_t)SP_PRODUCT_ONE; d += (uint32_t)SP_Q_ONE + 7u) {
        const int32_t a = sp_angle_q13(d, table);
        CHECK(a <= prev);
        prev = a;
    }
}

static void test_angle_fast(void)
{
    /* the inline reformulation (sp_arccos.h) equals sp_angle_q13 on the real arccos-shaped table's
     * structure: every T below 2^20 (all short octaves and the first long ones), then a sweep with an
     * odd stride up to and beyond 2^28 (clamped) */
    for (int i = 0; i < SP_ANGLE_TABLE_LEN; i++) table[i] = (uint16_t)(i * 58 + (i * i) % 37);
    const uint32_t one = (uint32_t)SP_PRODUCT_ONE;
    int bad = 0;
    for (uint32_t t = 0; t < (1u << 20); t++) bad += sp_angle_q13_fast(one - t, table) != sp_angle_q13(one - t, table);
    for (uint32_t d = 0; d <= one + 40000u; d += 997u) bad += sp_angle_q13_fast(d, table) != sp_angle_q13(d, table);
    CHECK(bad == 0);
}

int main(void)
{
    sp_port_init();
    RUN(test_isqrt);
    RUN(test_qmul);
    RUN(test_normalize);
    RUN(test_inclination);
    RUN(test_dense);
    RUN(test_dense_extremes);
    RUN(test_requant);
    RUN(test_nns_select);
    RUN(test_angle_lookup);
    RUN(test_angle_fast);
    sp_print(sp_dense_is_simd() ? "simd kernel: on\n" : "simd kernel: off\n");
    sp_port_exit(sp_test_summary("kernels"));
    return 0;
}
