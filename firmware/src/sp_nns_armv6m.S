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
