/* The case's model blob and frames, built in from the case directory (-Wa,-I<case dir>). */
    .section .rodata.qb_case_blob, "a"
    .balign 64
    .global qb_case_blob
qb_case_blob:
    .incbin "blob.qbev"
    .global qb_case_blob_end
qb_case_blob_end:

    .section .rodata.qb_case_frames, "a"
    .balign 4
    .global qb_case_frames
qb_case_frames:
    .incbin "frames.bin"
    .global qb_case_frames_end
qb_case_frames_end:

    .section .note.GNU-stack, "", %progbits
