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
