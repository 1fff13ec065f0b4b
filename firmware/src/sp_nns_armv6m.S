/* Eq. 2 on ARMv6-M (Cortex-M0/M0+): the neighbour loop of sp_nns_blend.
 *
 *   void sp_nns_blend_armv6m(const sp_blend_args *a);
 *
 * For each selected neighbour l with w[l] != 0 and each output quaternion o of its row
 * p = proto_out + sel[l] * 4 * n_outputs:
 *     dot = <p_o, first_o>,  s = dot < 0 ? -w[l] : w[l],  acc[4o + c] += s * p_o[c]
 * exactly as the C loop (sp_nns.c): dot is exact in int32 (|dot| <= 2^30), s = (w ^ m) - m with
 * m = dot >> 31, and the products and sums are the same integers (|acc| <= (2^15 + k) * 2^14 <
 * 2^31), hence bit-exact. The 4 components of p_o are extracted once (SXTH / ASR #16 of two words)
 * and serve both the dot product and the accumulation; the pointers to first_o and acc live in
 * r10 and r9 (MOV reaches the high registers), w[l] in r8: 39 instructions per output quaternion
 * (gcc: about 62 on this core) and about 25 per neighbour. Rows are 8 bytes per quaternion and
 * 4-byte aligned (codegen), k >= 1, n_outputs >= 1.
 */
    .syntax unified
    .cpu cortex-m0
    .thumb
    .text

/* sp_blend_args (sp_nns.c) */
    .set A_PROTO, 0
    .set A_SEL, 4
    .set A_W, 8
    .set A_K, 12
    .set A_FIRST, 16
    .set A_ACC, 20
    .set A_NOUT, 24
/* local frame */
    .set F_PROTO, 0
    .set F_SEL, 4
    .set F_W, 8
    .set F_WEND, 12
    .set F_FIRST, 16
    .set F_ACC, 20
    .set F_ROW, 24
    .set FRAME, 28

    .align 2
    .global sp_nns_blend_armv6m
    .type sp_nns_blend_armv6m, %function
    .thumb_func
sp_nns_blend_armv6m:
    push    {r4-r7, lr}
    mov     r4, r8
    mov     r5, r9
    mov     r6, r10
    mov     r7, r11
    push    {r4-r7}
    sub     sp, sp, #FRAME
    ldr     r1, [r0, #A_PROTO]
    str     r1, [sp, #F_PROTO]
    ldr     r1, [r0, #A_SEL]
    str     r1, [sp, #F_SEL]
    ldr     r1, [r0, #A_W]
    str     r1, [sp, #F_W]
    ldr     r2, [r0, #A_K]
    lsls    r2, r2, #1
    adds    r2, r1, r2
    str     r2, [sp, #F_WEND]
    ldr     r1, [r0, #A_FIRST]
    str     r1, [sp, #F_FIRST]
    ldr     r1, [r0, #A_ACC]
    str     r1, [sp, #F_ACC]
    ldr     r1, [r0, #A_NOUT]
    lsls    r1, r1, #3
    str     r1, [sp, #F_ROW]        /* bytes per prototype row */
.Lneighbour:
    ldr     r1, [sp, #F_W]
    ldrh    r3, [r1]
    adds    r1, #2
    str     r1, [sp, #F_W]
    ldr     r2, [sp, #F_SEL]
    ldrh    r0, [r2]
    adds    r2, #2
    str     r2, [sp, #F_SEL]
    cmp     r3, #0
    beq     .Lnext                  /* adds nothing (the farthest selected has weight 0) */
    mov     r8, r3
    ldr     r2, [sp, #F_ROW]
    muls    r0, r2, r0
    ldr     r1, [sp, #F_PROTO]
    adds    r0, r0, r1              /* p: the neighbour's row */
    adds    r2, r0, r2
    mov     r12, r2                 /* its end */
    ldr     r1, [sp, #F_FIRST]
    mov     r10, r1
    ldr     r1, [sp, #F_ACC]
    mov     r9, r1
.Lquat:
    ldmia   r0!, {r4, r6}
    asrs    r5, r4, #16             /* p1 */
    sxth    r4, r4                  /* p0 */
    asrs    r7, r6, #16             /* p3 */
    sxth    r6, r6                  /* p2 */
    mov     r1, r10
    ldmia   r1!, {r2, r3}           /* first: (f0, f1), (f2, f3) */
    mov     r10, r1
    sxth    r1, r2
    muls    r1, r4, r1
    asrs    r2, r2, #16
    muls    r2, r5, r2
    adds    r1, r1, r2
    sxth    r2, r3
    muls    r2, r6, r2
    adds    r1, r1, r2
    asrs    r3, r3, #16
    muls    r3, r7, r3
    adds    r1, r1, r3              /* dot */
    asrs    r1, r1, #31
    mov     r2, r8
    eors    r2, r1
    subs    r2, r2, r1              /* s = +-w */
    muls    r4, r2, r4
    muls    r5, r2, r5
    muls    r6, r2, r6
    muls    r7, r2, r7
    mov     r1, r9
    ldmia   r1!, {r2, r3}
    adds    r4, r4, r2
    adds    r5, r5, r3
    ldmia   r1!, {r2, r3}
    adds    r6, r6, r2
    adds    r7, r7, r3
    mov     r1, r9
    stmia   r1!, {r4-r7}
    mov     r9, r1
    cmp     r0, r12
    bne     .Lquat
.Lnext:
    ldr     r1, [sp, #F_W]
    ldr     r2, [sp, #F_WEND]
    cmp     r1, r2
    beq     .Ldone
    b       .Lneighbour
.Ldone:
    add     sp, sp, #FRAME
    pop     {r4-r7}
    mov     r8, r4
    mov     r9, r5
    mov     r10, r6
    mov     r11, r7
    pop     {r4-r7, pc}
    .size sp_nns_blend_armv6m, . - sp_nns_blend_armv6m

/* Eq. 1 distances to every prototype, the nearest, the farthest and the first radix histogram.
 *
 *   void sp_nns_dist_armv6m(const int16_t *x, uint32_t n_features, const int16_t *protos,
 *                           uint32_t n_protos, const uint16_t *table, int32_t *dist, uint16_t *hist,
 *                           int32_t out[3]);
 *
 * The contract of sp_nns_dist_armv7em (sp_nns_armv7em.S): dist[p] = sum_s angle(|<x_s, p_s>|),
 * out = {smallest D, its lowest index, largest D}, hist[D >> 9]++ for every p (hist cleared by the
 * caller), the angle of sp_arccos.h: T = 2^28 - |dot|; T < 16 (or negative) reads table[T]; else
 * c = CLZ(T), u = T << c, knot = table + (27 - c) * 17 + (u >> 27), frac = (u >> 15) & 0xfff,
 * angle = a + (((b - a) * frac + 2048) >> 12). ARMv6-M has no CLZ: for 16 <= T <= 2^28 the byte
 * v = T >> s with s = 20, 12 or 4 (the first that leaves v != 0; v <= 256) gives
 * c = 32 - s - bitlen(v) from the 257-byte table .Lbitlen (bitlen(v) = floor(log2 v) + 1), which
 * is CLZ(T) because 2^(s + bitlen(v) - 1) <= T < 2^(s + bitlen(v)). The dot product takes the
 * 4 components of both quaternions from two words each (SXTH / ASR #16) and 4 MULS; d, the knot
 * base, the end of x, 2^28 and 2048 live in r8-r12 and lr holds the end of the prototypes. About
 * 49 instructions per feature quaternion and 25 per prototype (gcc: about 86 and 30 on this core,
 * with a libgcc __clzsi2 call). n_features >= 1, n_protos >= 1, x and protos 4-byte aligned.
 */
    .set D_X, 0
    .set D_DIST, 4
    .set D_BEST, 8
    .set D_BESTPTR, 12
    .set D_WORST, 16
    .set D_HIST, 20
    .set D_TABLE, 24
    .set D_DIST0, 28
    .set D_FRAME, 32
    /* after push {r4-r7, lr}, push {r8-r11} (36 bytes) and the frame: the stack arguments */
    .set D_ARG_TABLE, D_FRAME + 36
    .set D_ARG_DIST, D_FRAME + 40
    .set D_ARG_HIST, D_FRAME + 44
    .set D_ARG_OUT, D_FRAME + 48

    .align 2
    .global sp_nns_dist_armv6m
    .type sp_nns_dist_armv6m, %function
    .thumb_func
sp_nns_dist_armv6m:
    push    {r4-r7, lr}
    mov     r4, r8
    mov     r5, r9
    mov     r6, r10
    mov     r7, r11
    push    {r4-r7}
    sub     sp, sp, #D_FRAME
    str     r0, [sp, #D_X]
    lsls    r1, r1, #3              /* bytes per prototype */
    adds    r4, r0, r1
    mov     r10, r4                 /* end of x */
    muls    r3, r1, r3
    adds    r3, r2, r3
    mov     lr, r3                  /* end of the prototypes */
    mov     r0, r2
    ldr     r4, [sp, #D_ARG_TABLE]
    str     r4, [sp, #D_TABLE]
    movs    r5, #230
    lsls    r5, r5, #2
    subs    r5, #2                  /* 918 = 2 * 27 * 17: the knot base for c = 0 */
    adds    r4, r4, r5
    mov     r9, r4
    movs    r4, #1
    lsls    r4, r4, #28
    mov     r11, r4                 /* 2^28, |dot| of equal quaternions */
    movs    r4, #1
    lsls    r4, r4, #11
    mov     r12, r4                 /* 2048, the interpolation's rounding term */
    ldr     r4, [sp, #D_ARG_DIST]
    str     r4, [sp, #D_DIST]
    str     r4, [sp, #D_DIST0]
    str     r4, [sp, #D_BESTPTR]
    ldr     r4, [sp, #D_ARG_HIST]
    str     r4, [sp, #D_HIST]
    movs    r4, #1
    lsls    r4, r4, #31
    subs    r4, #1
    str     r4, [sp, #D_BEST]       /* INT32_MAX */
    movs    r4, #0
    str     r4, [sp, #D_WORST]
.Ldproto:
    ldr     r1, [sp, #D_X]
    movs    r3, #0
    mov     r8, r3                  /* d */
.Ldfeat:
    ldmia   r0!, {r4, r5}           /* prototype: (p0, p1), (p2, p3) */
    ldmia   r1!, {r6, r7}           /* x: (x0, x1), (x2, x3) */
    sxth    r2, r4
    sxth    r3, r6
    muls    r2, r3, r2
    asrs    r4, r4, #16
    asrs    r6, r6, #16
    muls    r4, r6, r4
    adds    r2, r2, r4
    sxth    r3, r5
    sxth    r6, r7
    muls    r3, r6, r3
    adds    r2, r2, r3
    asrs    r5, r5, #16
    asrs    r7, r7, #16
    muls    r5, r7, r5
    adds    r2, r2, r5              /* dot */
    asrs    r3, r2, #31
    eors    r2, r3
    subs    r2, r2, r3              /* |dot| */
    mov     r3, r11
    subs    r2, r3, r2              /* T */
    cmp     r2, #16
    blt     .Ldsmall
    lsrs    r4, r2, #20
    bne     .Ld20
    lsrs    r4, r2, #12
    bne     .Ld12
    lsrs    r4, r2, #4
    movs    r3, #28
    b       .Ldclz
.Ld12:
    movs    r3, #20
    b       .Ldclz
.Ld20:
    movs    r3, #12
.Ldclz:
    adr     r5, .Lbitlen
    ldrb    r4, [r5, r4]
    subs    r3, r3, r4              /* c = CLZ(T) */
    lsls    r2, r2, r3              /* u */
    lsls    r4, r3, #4
    adds    r4, r4, r3              /* 17 c */
    lsrs    r5, r2, #27
    subs    r5, r5, r4
    lsls    r5, r5, #1
    add     r5, r5, r9              /* the knot */
    ldrh    r6, [r5]
    ldrh    r7, [r5, #2]
    lsls    r2, r2, #5
    lsrs    r2, r2, #20             /* frac */
    subs    r7, r7, r6
    muls    r7, r2, r7
    add     r7, r7, r12
    asrs    r7, r7, #12
    adds    r6, r6, r7              /* the angle */
.Ldadd:
    add     r8, r8, r6
    cmp     r1, r10
    bne     .Ldfeat
    b       .Ldstore
.Ldsmall:
    cmp     r2, #0
    bge     1f
    movs    r2, #0
1:
    ldr     r5, [sp, #D_TABLE]
    lsls    r2, r2, #1
    ldrh    r6, [r5, r2]
    b       .Ldadd
.Ldstore:
    mov     r3, r8
    ldr     r4, [sp, #D_DIST]
    stmia   r4!, {r3}
    str     r4, [sp, #D_DIST]
    ldr     r5, [sp, #D_BEST]
    cmp     r3, r5
    bge     1f
    str     r3, [sp, #D_BEST]
    str     r4, [sp, #D_BESTPTR]    /* one past the nearest's entry */
1:
    ldr     r5, [sp, #D_WORST]
    cmp     r3, r5
    ble     1f
    str     r3, [sp, #D_WORST]
1:
    ldr     r5, [sp, #D_HIST]
    lsrs    r3, r3, #9
    lsls    r3, r3, #1
    ldrh    r6, [r5, r3]
    adds    r6, #1
    strh    r6, [r5, r3]
    cmp     r0, lr
    beq     .Ldend
    b       .Ldproto
.Ldend:
    ldr     r4, [sp, #D_ARG_OUT]
    ldr     r5, [sp, #D_BESTPTR]
    ldr     r6, [sp, #D_DIST0]
    subs    r5, r5, r6
    lsrs    r5, r5, #2
    subs    r5, #1                  /* the nearest's index */
    ldr     r6, [sp, #D_BEST]
    str     r6, [r4]
    str     r5, [r4, #4]
    ldr     r6, [sp, #D_WORST]
    str     r6, [r4, #8]
    add     sp, sp, #D_FRAME
    pop     {r4-r7}
    mov     r8, r4
    mov     r9, r5
    mov     r10, r6
    mov     r11, r7
    pop     {r4-r7, pc}
    .align 2
.Lbitlen: /* bitlen(v) = floor(log2 v) + 1 for v = 0 (unused), 1, ..., 256 */
    .byte 0
    .fill 1, 1, 1
    .fill 2, 1, 2
    .fill 4, 1, 3
    .fill 8, 1, 4
    .fill 16, 1, 5
    .fill 32, 1, 6
    .fill 64, 1, 7
    .fill 128, 1, 8
    .byte 9
    .align 2
    .size sp_nns_dist_armv6m, . - sp_nns_dist_armv6m
