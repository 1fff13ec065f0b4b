/* Eq. 2 for one neighbour on ARMv7E-M (Cortex-M4/M7): the inner loop of sp_nns_blend.
 *
 *   void sp_nns_blend_one_armv7em(const int16_t *p, const int16_t *first, uint32_t n_outputs,
 *                                 int32_t wl, int32_t *acc);
 *
 * For each output quaternion o: dot = <p_o, first_o> (SMUAD + SMLAD, exact: |dot| <= 2^30),
 * s = dot < 0 ? -wl : wl as (wl ^ (dot >> 31)) - (dot >> 31), then acc[4o + c] += s * p_o[c] with
 * SMLABB/SMLABT on the halfwords in place, so 14 instructions per output quaternion (gcc: about 24).
 * The caller guarantees 0 < wl <= 32767 (s fits the bottom halfword), n_outputs >= 1, p and first
 * 4-byte aligned (codegen aligns the prototypes; a row is 8 bytes per quaternion). The products and
 * sums are those of the C forms (no overflow: |acc| <= (2^15 + k) * 2^14 < 2^31), hence bit-exact.
 */
    .syntax unified
    .thumb
    .text

    .align 2
    .global sp_nns_blend_one_armv7em
    .type sp_nns_blend_one_armv7em, %function
    .thumb_func
sp_nns_blend_one_armv7em:
    push    {r4-r11, lr}
    ldr     r4, [sp, #36]           /* acc, the fifth argument */
.Lquat:
    ldrd    r5, r6, [r0], #8        /* p: (q0, q1), (q2, q3) */
    ldrd    r7, r8, [r1], #8        /* first */
    smuad   r8, r6, r8
    smlad   r8, r5, r7, r8          /* dot */
    eor     r9, r3, r8, asr #31
    sub     r9, r9, r8, asr #31     /* s = +-wl */
    ldm     r4, {r10, r11, r12, lr}
    smlabb  r10, r9, r5, r10
    smlabt  r11, r9, r5, r11
    smlabb  r12, r9, r6, r12
    smlabt  lr, r9, r6, lr
    stmia   r4!, {r10, r11, r12, lr}
    subs    r2, r2, #1
    bne     .Lquat
    pop     {r4-r11, pc}
    .size sp_nns_blend_one_armv7em, . - sp_nns_blend_one_armv7em

/* Eq. 1 distances to every prototype, the nearest, the farthest and the first radix histogram.
 *
 *   void sp_nns_dist_armv7em(const int16_t *x, uint32_t n_features, const int16_t *protos,
 *                            uint32_t n_protos, const uint16_t *table, int32_t *dist, uint16_t *hist,
 *                            int32_t out[3]);
 *
 * dist[p] = sum_s angle(|<x_s, p_s>|), out = {smallest D, its lowest index, largest D}, and
 * hist[D >> 9]++ for every p (hist cleared by the caller). The angle is sp_arccos.h's form:
 * T = 2^28 - |dot|; T < 16 (or negative: |dot| > 2^28 clamps to T = 0) reads table[T]; else
 * c = CLZ(T), u = T << c, knot = table + (27 - c) * 17 + (u >> 27), frac = (u >> 15) & 0xfff,
 * angle = a + (((b - a) * frac + 2048) >> 12). The constants are the scheme's (SP_ANGLE_*,
 * SP_NNS_HIST_BITS); sp_nns.c checks them at compile time, since this file is assembled without the
 * generated header. About 24 instructions per feature quaternion and 16 per prototype.
 * n_features >= 1, n_protos >= 1, x and protos 4-byte aligned.
 */
    .set D_X, 0
    .set D_NF, 4
    .set D_BESTPTR, 8
    .set D_TABLE, 12
    .set D_DIST0, 16
    /* after push {r4-r11, lr} (36 bytes) and the 20-byte frame: stack arguments */
    .set D_ARG_TABLE, 56
    .set D_ARG_DIST, 60
    .set D_ARG_HIST, 64
    .set D_ARG_OUT, 68

    .align 2
    .global sp_nns_dist_armv7em
    .type sp_nns_dist_armv7em, %function
    .thumb_func
sp_nns_dist_armv7em:
    push    {r4-r11, lr}
    sub     sp, sp, #20
    str     r0, [sp, #D_X]
    str     r1, [sp, #D_NF]
    mov     lr, r3                  /* prototypes left */
    mov     r0, r2                  /* prototype pointer */
    ldr     r4, [sp, #D_ARG_TABLE]
    str     r4, [sp, #D_TABLE]
    movw    r5, #918                /* 2 * 27 * 17: the knot base for c = 0 */
    add     r3, r4, r5              /* TABB */
    ldr     r10, [sp, #D_ARG_DIST]
    str     r10, [sp, #D_DIST0]
    str     r10, [sp, #D_BESTPTR]
    mvn     r11, #0x80000000        /* best = INT32_MAX */
    mov     r12, #0                 /* worst */
.Lproto:
    ldr     r1, [sp, #D_X]
    ldr     r2, [sp, #D_NF]
    mov     r9, #0                  /* d */
.Lfeat:
    ldrd    r4, r5, [r0], #8
    ldrd    r6, r7, [r1], #8
    smuad   r7, r5, r7
    smlad   r7, r4, r6, r7          /* dot */
    eor     r6, r7, r7, asr #31
    sub     r7, r6, r7, asr #31     /* |dot| */
    rsb     r7, r7, #0x10000000     /* T */
    cmp     r7, #16
    blt     .Lsmall
    clz     r6, r7
    lsl     r7, r7, r6              /* u */
    add     r6, r6, r6, lsl #4      /* 17 c */
    rsb     r6, r6, r7, lsr #27     /* (u >> 27) - 17 c */
    add     r8, r3, r6, lsl #1      /* the knot */
    ldrh    r6, [r8]
    ldrh    r8, [r8, #2]
    ubfx    r7, r7, #15, #12        /* frac */
    sub     r8, r8, r6
    mul     r8, r8, r7
    add     r8, r8, #2048
    add     r6, r6, r8, asr #12
.Ladd:
    add     r9, r9, r6
    subs    r2, r2, #1
    bne     .Lfeat
    str     r9, [r10], #4
    cmp     r9, r11
    bge     .Lnotbest
    mov     r11, r9
    str     r10, [sp, #D_BESTPTR]   /* one past the nearest's entry */
.Lnotbest:
    cmp     r9, r12
    it      gt
    movgt   r12, r9
    ldr     r4, [sp, #D_ARG_HIST]
    lsr     r5, r9, #9
    ldrh    r6, [r4, r5, lsl #1]
    add     r6, r6, #1
    strh    r6, [r4, r5, lsl #1]
    subs    lr, lr, #1
    bne     .Lproto
    ldr     r4, [sp, #D_ARG_OUT]
    ldr     r5, [sp, #D_BESTPTR]
    ldr     r6, [sp, #D_DIST0]
    sub     r5, r5, r6
    lsr     r5, r5, #2
    sub     r5, r5, #1              /* the nearest's index */
    str     r11, [r4]
    str     r5, [r4, #4]
    str     r12, [r4, #8]
    add     sp, sp, #20
    pop     {r4-r11, pc}
.Lsmall:
    cmp     r7, #0
    it      lt
    movlt   r7, #0
    ldr     r6, [sp, #D_TABLE]
    ldrh    r6, [r6, r7, lsl #1]
    b       .Ladd
    .size sp_nns_dist_armv7em, . - sp_nns_dist_armv7em
