/* The dense layer for ARMv6-M (Cortex-M0/M0+), requantisation fused in, 4 output rows per pass.
 *
 *   void sp_dense_fused_armv6m(const int16_t *x, const sp_fused_args *a);
 *
 * The same result as sp_dense_portable followed by the scheme's requantisation (sp_mlp.c), for
 * layers whose every shift n is >= 33 (trained layers; sp_mlp.c falls back to the C path
 * otherwise). ARMv6-M has 16-bit Thumb instructions, a 32x32->32 MULS, no multiply-accumulate, no
 * 64-bit product and only 8 registers that ALU instructions other than MOV/ADD/CMP can use, so:
 *
 * MAC. The 4 accumulators of a row group live in r8-r11 (ADD Rd, Rm reaches the high registers).
 * Per chunk of 4 inputs one LDM of two words gives the 4 int16 inputs (SXTH / ASR #16), kept in
 * r2-r5 for the 4 rows; per row one weight word (bytes w0, w2, w1, w3, sp_types.h) yields its 4
 * sign-extended bytes by SXTB, ASR #8, SXTB, ASR #8, SXTB, ASR #8 (the last shift leaves w3
 * sign-extended), each multiplied (MULS) and added: 15 instructions per 4 MACs, 67 per chunk of 16
 * MACs with the input loads and the loop. The sums are exact integers (codegen proves they never
 * overflow int32), so their order does not matter: bit-exact.
 *
 * Requantisation, per row: hi = floor(acc * M / 2^32) without a 64-bit multiply, from 16-bit
 * halves: acc = ah*2^16 + al (ah signed, al in [0, 2^16)), M = mh*2^16 + ml (M < 2^31, so
 * mh < 2^15):
 *     acc*M = p3*2^32 + (p1 + p2)*2^16 + p0,   p0 = al*ml, p1 = al*mh, p2 = ah*ml, p3 = ah*mh
 * every product exact in 32 bits (p0 as unsigned, |p2| <= 2^15 (2^16 - 1) < 2^31). With
 * p2 = (p2 >> 16)*2^16 + (p2 & 0xffff) (arithmetic shift = floor):
 *     hi = p3 + (p2 >> 16) + ((p1 + (p2 & 0xffff) + (p0 >> 16)) >>> 16)
 * where the sum in the last term is non-negative and below 2^31 + 2^17 < 2^32 (unsigned, no
 * overflow). Then, as the C path: t = hi >> (n - 33), y = (t + 1) >> 1, clamped to
 * [-2^14, 2^14] (hidden, the hardtanh SP_ACT_MIN/MAX) or int16 (output layer). The clamp tests
 * y >> L in {-1, 0} (L = 14 or 15: y in [-2^L, 2^L)) with one ADD and one unsigned compare and
 * only leaves the straight path when y must be clamped. About 29 instructions per output.
 * n_chunks >= 1, n_groups >= 1, y 2-byte aligned, x and bias 4-byte aligned.
 */
    .syntax unified
    .cpu cortex-m0
    .thumb
    .text

/* sp_fused_args (sp_mlp.c): w, bias, mult, shift, y, n_chunks, n_groups, hidden at 0..28 */
    .set A_W, 0
    .set A_BIAS, 4
    .set A_MULT, 8
    .set A_SHIFT, 12
    .set A_Y, 16
    .set A_NCHUNKS, 20
    .set A_NGROUPS, 24
    .set A_HIDDEN, 28
/* local frame */
    .set F_X, 0
    .set F_W, 4
    .set F_BIAS, 8
    .set F_MULT, 12
    .set F_SHIFT, 16
    .set F_Y, 20
    .set F_GROUPS, 24
    .set FRAME, 28

    /* one row of a chunk: \acc += x0*w0 + x1*w1 + x2*w2 + x3*w3 (x0..x3 in r2, r3, r4, r5) */
    .macro ROW acc
    ldmia   r1!, {r6}
    sxtb    r7, r6
    muls    r7, r2, r7
    add     \acc, r7
    asrs    r6, r6, #8
    sxtb    r7, r6
    muls    r7, r4, r7
    add     \acc, r7
    asrs    r6, r6, #8
    sxtb    r7, r6
    muls    r7, r3, r7
    add     \acc, r7
    asrs    r6, r6, #8
    muls    r6, r5, r6
    add     \acc, r6
    .endm

    /* requantise row \r of the group (accumulator \acc): mult pointer r5, shift pointer r6, y r7;
     * \lim = 14 (hidden: [-2^14, 2^14]) or 15 (output: [-2^15, 2^15 - 1]) */
    .macro REQ acc, r, lim
    mov     r0, \acc
    ldr     r1, [r5, #4*\r]
    uxth    r2, r0
    asrs    r0, r0, #16
    uxth    r3, r1
    lsrs    r1, r1, #16
    mov     r4, r2
    muls    r4, r3, r4
    muls    r2, r1, r2
    muls    r3, r0, r3
    muls    r0, r1, r0
    lsrs    r4, r4, #16
    adds    r2, r2, r4
    uxth    r4, r3
    adds    r2, r2, r4
    lsrs    r2, r2, #16
    asrs    r3, r3, #16
    adds    r0, r0, r3
    adds    r0, r0, r2
    ldrb    r2, [r6, #\r]
    subs    r2, #33
    asrs    r0, r0, r2
    adds    r0, #1
    asrs    r0, r0, #1
    asrs    r2, r0, #\lim
    adds    r2, #1
    cmp     r2, #1
    bls     2f
    movs    r2, #1
    lsls    r2, r2, #\lim
    cmp     r0, #0
    blt     1f
    .if \lim == 14
    mov     r0, r2
    .else
    subs    r0, r2, #1
    .endif
    b       2f
1:
    rsbs    r0, r2, #0
2:
    strh    r0, [r7, #2*\r]
    .endm

    .macro GROUPS lim, tag
.Lg\tag:
    ldr     r7, [sp, #F_BIAS]
    ldmia   r7!, {r2-r5}
    str     r7, [sp, #F_BIAS]
    mov     r8, r2
    mov     r9, r3
    mov     r10, r4
    mov     r11, r5
    ldr     r0, [sp, #F_X]
    ldr     r1, [sp, #F_W]
.Lc\tag:
    ldmia   r0!, {r3, r5}
    sxth    r2, r3
    asrs    r3, r3, #16
    sxth    r4, r5
    asrs    r5, r5, #16
    ROW     r8
    ROW     r9
    ROW     r10
    ROW     r11
    cmp     r0, r12
    bne     .Lc\tag
    str     r1, [sp, #F_W]
    ldr     r5, [sp, #F_MULT]
    ldr     r6, [sp, #F_SHIFT]
    ldr     r7, [sp, #F_Y]
    REQ     r8, 0, \lim
    REQ     r9, 1, \lim
    REQ     r10, 2, \lim
    REQ     r11, 3, \lim
    adds    r5, #16
    str     r5, [sp, #F_MULT]
    adds    r6, #4
    str     r6, [sp, #F_SHIFT]
    adds    r7, #8
    str     r7, [sp, #F_Y]
    ldr     r0, [sp, #F_GROUPS]
    subs    r0, #1
    str     r0, [sp, #F_GROUPS]
    beq     .Le\tag
    b       .Lg\tag
.Le\tag:
    .endm

    .align 2
    .global sp_dense_fused_armv6m
    .type sp_dense_fused_armv6m, %function
    .thumb_func
sp_dense_fused_armv6m:
    push    {r4-r7, lr}
    mov     r4, r8
    mov     r5, r9
    mov     r6, r10
    mov     r7, r11
    push    {r4-r7}
    sub     sp, sp, #FRAME
    str     r0, [sp, #F_X]
    ldr     r2, [r1, #A_NCHUNKS]
    lsls    r2, r2, #3
    adds    r2, r0, r2
    mov     r12, r2 /* end of x: the chunk loop's bound, the same for every group */
    ldr     r2, [r1, #A_W]
    str     r2, [sp, #F_W]
    ldr     r2, [r1, #A_BIAS]
    str     r2, [sp, #F_BIAS]
    ldr     r2, [r1, #A_MULT]
    str     r2, [sp, #F_MULT]
    ldr     r2, [r1, #A_SHIFT]
    str     r2, [sp, #F_SHIFT]
    ldr     r2, [r1, #A_Y]
    str     r2, [sp, #F_Y]
    ldr     r2, [r1, #A_NGROUPS]
    str     r2, [sp, #F_GROUPS]
    ldr     r2, [r1, #A_HIDDEN]
    cmp     r2, #0
    bne     .Lhidden
    b       .Loutput
.Lhidden:
    GROUPS  14, h
    b       .Ldone
.Loutput:
    GROUPS  15, o
.Ldone:
    add     sp, sp, #FRAME
    pop     {r4-r7}
    mov     r8, r4
    mov     r9, r5
    mov     r10, r6
    mov     r11, r7
    pop     {r4-r7, pc}
    .size sp_dense_fused_armv6m, . - sp_dense_fused_armv6m
