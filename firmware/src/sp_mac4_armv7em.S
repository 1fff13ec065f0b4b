/* Multiply-accumulate core of the dense layer for ARMv7E-M (Cortex-M4/M7), 4 output rows per pass.
 *
 *   void sp_mac_layer_armv7em(const int16_t *x, const int8_t *w, uint32_t n_chunks, uint32_t n_groups,
 *                             const int32_t *bias, int32_t *acc);
 *
 * acc[o] = bias[o] + sum_i x[i] * w[o][i] for all out_pad = 4 * n_groups rows, weights in the
 * interleaved order of sp_types.h (per group of 4 rows and chunk of 4 inputs: 4 words with bytes
 * w0, w2, w1, w3). Per chunk: one LDRD of the inputs shared by the 4 rows, one LDM of the 4 weight
 * words, and per row SXTB16, SMLAD, SXTB16 ROR #8, SMLAD; the chunk loop is unrolled twice, so
 * about 19 instructions per 16 multiply-accumulates. The sums are exactly those of
 * sp_dense_portable (integers; codegen proves they never overflow int32), hence bit-exact.
 * n_chunks >= 1, n_groups >= 1.
 *
 *   void sp_dense_fused_armv7em(const int16_t *x, const sp_fused_args *a);
 *
 * The same loop with the requantisation fused in (layers whose every shift is >= 33, the case of
 * trained layers): the 4 accumulators of a group never leave their registers. Per row
 *   t = SMMUL(acc, M) = floor(acc * M / 2^32),  t >>= (n - 33)        (floor(acc * M / 2^(n-1)))
 *   output layer: y = SSAT16((t + 1) >> 1)                              (round half up, int16)
 *   hidden layer: y = (SSAT16(t) + 1) >> 1
 * The hidden form equals clamp((t + 1) >> 1, -2^14, 2^14): inside (-2^15, 2^15) SSAT does nothing;
 * t >= 2^15 - 1 gives (2^15 - 1 + 1) >> 1 = 2^14 and t <= -2^15 gives (-2^15 + 1) >> 1 = -2^14
 * (arithmetic shift), exactly the hardtanh limits SP_ACT_MIN/MAX (sp_mlp.c checks them against
 * the scheme: this file is assembled without the generated header's include path). The 4 shift bytes of a group are read as one word (unaligned LDR is allowed on
 * ARMv7-M) and reduced by 33 bytewise with one SUB (every byte is >= 33, so no borrow crosses a
 * byte); ASR by register uses the bottom byte. The rows are packed in pairs (PKHBT) and stored
 * with one STRD (y 4-byte aligned). About 9.5 instructions per hidden output and 8.5 per final
 * output instead of a separate pass over acc[].
 */
    .syntax unified
    .thumb
    .text

    .macro CHUNK
    ldrd    r8, r9, [r0], #8
    ldmia   r1!, {r10, r11, r12, lr}
    sxtb16  r3, r10
    smlad   r4, r3, r8, r4
    sxtb16  r10, r10, ror #8
    smlad   r4, r10, r9, r4
    sxtb16  r3, r11
    smlad   r5, r3, r8, r5
    sxtb16  r11, r11, ror #8
    smlad   r5, r11, r9, r5
    sxtb16  r3, r12
    smlad   r6, r3, r8, r6
    sxtb16  r12, r12, ror #8
    smlad   r6, r12, r9, r6
    sxtb16  r3, lr
    smlad   r7, r3, r8, r7
    sxtb16  lr, lr, ror #8
    smlad   r7, lr, r9, r7
    .endm

/* frame after the push of r0-r11, lr (13 words) and the 3-word local area:
 * [sp, #0] x base, [sp, #4] n_chunks, [sp, #8] groups left; the stack arguments bias at [sp, #64], acc at [sp, #68] */
    .set X_BASE, 0
    .set N_CHUNKS, 4
    .set GROUPS, 8
    .set BIAS, 12 + 52 + 0
    .set ACC, 12 + 52 + 4

    .align 2
    .global sp_mac_layer_armv7em
    .type sp_mac_layer_armv7em, %function
    .thumb_func
sp_mac_layer_armv7em:
    push    {r0-r11, lr}
    sub     sp, sp, #12
    str     r0, [sp, #X_BASE]
    str     r2, [sp, #N_CHUNKS]
    str     r3, [sp, #GROUPS]
.Lgroup:
    ldr     r3, [sp, #BIAS]
    ldmia   r3!, {r4-r7}
    str     r3, [sp, #BIAS]
    ldr     r0, [sp, #X_BASE]
    ldr     r2, [sp, #N_CHUNKS]
    tst     r2, #1
    beq     .Lpairs
    CHUNK
    subs    r2, r2, #1
    beq     .Lstore
.Lpairs:
    CHUNK
    CHUNK
    subs    r2, r2, #2
    bne     .Lpairs
.Lstore:
    ldr     r3, [sp, #ACC]
    stmia   r3!, {r4-r7}
    str     r3, [sp, #ACC]
    ldr     r3, [sp, #GROUPS]
    subs    r3, r3, #1
    str     r3, [sp, #GROUPS]
    bne     .Lgroup
    add     sp, sp, #12
    pop     {r0-r11, pc}
    .size sp_mac_layer_armv7em, . - sp_mac_layer_armv7em

/* sp_fused_args (sp_kernels.h): w, bias, mult, shift, y, n_chunks, n_groups, hidden at 0..28 */
    .set A_W, 0
    .set A_BIAS, 4
    .set A_MULT, 8
    .set A_SHIFT, 12
    .set A_Y, 16
    .set A_NCHUNKS, 20
    .set A_NGROUPS, 24
    .set A_HIDDEN, 28
/* local frame: [sp, #0] x base, #4 n_chunks, #8 groups left, #12 bias, #16 mult, #20 shift, #24 y */
    .set F_X, 0
    .set F_NCHUNKS, 4
    .set F_GROUPS, 8
    .set F_BIAS, 12
    .set F_MULT, 16
    .set F_SHIFT, 20
    .set F_Y, 24

    /* one requantised row: \acc = requant(\acc * \m >> ... ), shift byte in the bottom of r12 */
    .macro REQ_HIDDEN acc, m
    smmul   \acc, \acc, \m
    asr     \acc, \acc, r12
    ssat    \acc, #16, \acc
    add     \acc, \acc, #1
    asr     \acc, \acc, #1
    .endm
    .macro REQ_OUTPUT acc, m
    smmul   \acc, \acc, \m
    asr     \acc, \acc, r12
    add     \acc, \acc, #1
    ssat    \acc, #16, \acc, asr #1
    .endm

    /* the group loop; \req is REQ_HIDDEN or REQ_OUTPUT */
    .macro FUSED_GROUPS req, tag
.Lfg\tag:
    ldr     r3, [sp, #F_BIAS]
    ldmia   r3!, {r4-r7}
    str     r3, [sp, #F_BIAS]
    ldr     r0, [sp, #F_X]
    ldr     r2, [sp, #F_NCHUNKS]
    tst     r2, #1
    beq     .Lfp\tag
    CHUNK
    subs    r2, r2, #1
    beq     .Lfr\tag
.Lfp\tag:
    CHUNK
    CHUNK
    subs    r2, r2, #2
    bne     .Lfp\tag
.Lfr\tag:
    ldr     r0, [sp, #F_MULT]
    ldmia   r0!, {r8-r11}
    str     r0, [sp, #F_MULT]
    ldr     r0, [sp, #F_SHIFT]
    ldr     r12, [r0], #4
    str     r0, [sp, #F_SHIFT]
    sub     r12, r12, #0x21212121
    \req    r4, r8
    lsr     r12, r12, #8
    \req    r5, r9
    lsr     r12, r12, #8
    \req    r6, r10
    lsr     r12, r12, #8
    \req    r7, r11
    pkhbt   r4, r4, r5, lsl #16
    pkhbt   r6, r6, r7, lsl #16
    ldr     r0, [sp, #F_Y]
    strd    r4, r6, [r0], #8
    str     r0, [sp, #F_Y]
    ldr     r3, [sp, #F_GROUPS]
    subs    r3, r3, #1
    str     r3, [sp, #F_GROUPS]
    bne     .Lfg\tag
    .endm

    .align 2
    .global sp_dense_fused_armv7em
    .type sp_dense_fused_armv7em, %function
    .thumb_func
sp_dense_fused_armv7em:
    push    {r4-r11, lr}
    sub     sp, sp, #28
    str     r0, [sp, #F_X]
    ldr     r2, [r1, #A_NCHUNKS]
    str     r2, [sp, #F_NCHUNKS]
    ldr     r2, [r1, #A_NGROUPS]
    str     r2, [sp, #F_GROUPS]
    ldr     r2, [r1, #A_BIAS]
    str     r2, [sp, #F_BIAS]
    ldr     r2, [r1, #A_MULT]
    str     r2, [sp, #F_MULT]
    ldr     r2, [r1, #A_SHIFT]
    str     r2, [sp, #F_SHIFT]
    ldr     r2, [r1, #A_Y]
    str     r2, [sp, #F_Y]
    ldr     r2, [r1, #A_HIDDEN]
    ldr     r1, [r1, #A_W]
    cmp     r2, #0
    beq     .Lfused_output
    FUSED_GROUPS REQ_HIDDEN, h
    b       .Lfused_done
.Lfused_output:
    FUSED_GROUPS REQ_OUTPUT, o
.Lfused_done:
    add     sp, sp, #28
    pop     {r4-r11, pc}
    .size sp_dense_fused_armv7em, . - sp_dense_fused_armv7em
