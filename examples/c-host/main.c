/*
 * The C host example (Linux): loads a model blob, runs frames from a raw input file through
 * the C API (quadbev.h) and prints, per frame, the report line and the decoded boxes.
 *
 *   qb-host BLOB FRAMES
 *
 * FRAMES holds, per frame, the bytes of the graph inputs 0 .. QUADBEV_WARP_FIRST_INPUT-1 as
 * their tensors hold them (an image input: pixel - 128, NHWC), then the ego pose (x, y, yaw:
 * little-endian float); the history's warp grids are computed from the poses by the library.
 * A camera input (int8, zero point -128) is handed over as pixels (qb_engine_set_pixels).
 * model.h (`quadbev quantize --constants model.h`) gives the warp configuration; every size
 * is asked from the library at run time and allocated here (the firmware example reserves
 * them statically instead). Exit codes: 0 done, 1 usage or I/O, 2 an API error.
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "model.h"
#include "quadbev.h"

static void check(QbStatus s, const char *what) {
    if (s != QB_OK) {
        fprintf(stdout, "error=%s code=%d msg=%s\n", what, (int)s, qb_error_message(s));
        exit(2);
    }
}

static void *read_file(const char *path, size_t *len, size_t align) {
    FILE *f = fopen(path, "rb");
    long n;
    void *buf;
    if (f == NULL || fseek(f, 0, SEEK_END) != 0 || (n = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
        fprintf(stderr, "cannot read %s\n", path);
        exit(1);
    }
    /* aligned_alloc wants a multiple of the alignment. */
    buf = aligned_alloc(align, ((size_t)n + align - 1u) / align * align + align);
    if (buf == NULL || fread(buf, 1, (size_t)n, f) != (size_t)n) {
        fprintf(stderr, "cannot read %s\n", path);
        exit(1);
    }
    fclose(f);
    *len = (size_t)n;
    return buf;
}

/* Zeroed memory at an alignment (the library reads a storage's handle fields before it
 * writes them: never-written heap bytes must be cleared first). */
static void *alloc(size_t bytes, size_t align) {
    size_t n = (bytes + align - 1u) / align * align + align;
    void *p = aligned_alloc(align, n);
    if (p == NULL) {
        fprintf(stderr, "out of memory\n");
        exit(1);
    }
    memset(p, 0, n);
    return p;
}

static float le_f32(const uint8_t *b) {
    uint32_t u = (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 | (uint32_t)b[3] << 24;
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

int main(int argc, char **argv) {
    size_t blob_len, frames_len, storage_bytes, frame_bytes = 12u, n;
    size_t in_bytes[QUADBEV_WARP_FIRST_INPUT], max_pixels = 0;
    int is_pixels[QUADBEV_WARP_FIRST_INPUT];
    uint8_t *pixels;
    uint8_t *blob, *frames;
    void *storage, *arena, *scratch, *state;
    QbModel *model;
    QbEngine *engine;
    QbRequirements req;
    QbWarpConfig warp;
    QbFrameReport rep;
    QbBox *boxes;
    char line[1600];
    uint32_t i;
    uint64_t k, count;

    if (argc != 3) {
        fprintf(stderr, "usage: %s BLOB FRAMES\n", argv[0]);
        return 1;
    }
    blob = read_file(argv[1], &blob_len, 64u);
    frames = read_file(argv[2], &frames_len, 16u);

    /* Load and check the blob in place. */
    check(qb_model_storage_size(blob, blob_len, &storage_bytes), "qb_model_storage_size");
    storage = alloc(storage_bytes, QB_STATE_ALIGN);
    check(qb_model_load(blob, blob_len, storage, storage_bytes, &model), "qb_model_load");

    /* The engine over memory of the sizes the model asks for. */
    check(qb_model_requirements(model, &req), "qb_model_requirements");
    /* The storage formulas of quadbev.h give the same bytes on this 64-bit host as on the ECU. */
    if (storage_bytes != QUADBEV_MODEL_STORAGE_BYTES ||
        req.engine_state_bytes != QUADBEV_ENGINE_STATE_BYTES || req.arena_bytes != QUADBEV_ARENA_BYTES) {
        printf("error=model.h sizes differ from qb_model_requirements\n");
        return 2;
    }
    arena = alloc(req.arena_bytes, req.arena_align);
    scratch = alloc(req.scratch_bytes, req.scratch_align);
    state = alloc(req.engine_state_bytes, req.state_align);
    warp.first_input = QUADBEV_WARP_FIRST_INPUT;
    warp.slots = QUADBEV_HISTORY;
    warp.x_min = QUADBEV_WARP_X_MIN;
    warp.y_min = QUADBEV_WARP_Y_MIN;
    warp.cell = QUADBEV_WARP_CELL;
    warp.nx = QUADBEV_WARP_NX;
    warp.ny = QUADBEV_WARP_NY;
    check(qb_engine_init(model, &warp, arena, req.arena_bytes, scratch, req.scratch_bytes, state,
                         req.engine_state_bytes, &engine),
          "qb_engine_init");
    for (i = 0; i < QUADBEV_WARP_FIRST_INPUT; i++) {
        QbTensorInfo info;
        check(qb_model_input_info(model, i, &info), "qb_model_input_info");
        in_bytes[i] = info.bytes;
        frame_bytes += info.bytes;
        /* The quantizer's camera input: int8 with zero point -128 (pixel - 128). */
        is_pixels[i] = info.elem == QB_ELEM_I8 && info.zero_point == -128;
        if (is_pixels[i] && info.bytes > max_pixels) {
            max_pixels = info.bytes;
        }
        printf("input %u bytes=%zu pixels=%d\n", i, info.bytes, is_pixels[i]);
    }
    pixels = alloc(max_pixels + 1u, 16u);
    if (frames_len % frame_bytes != 0u) {
        fprintf(stderr, "%s: %zu bytes is not a whole number of %zu-byte frames\n", argv[2],
                frames_len, frame_bytes);
        return 1;
    }
    printf("model arena=%zu scratch=%zu model_storage=%zu engine_state=%zu frames=%zu\n",
           req.arena_bytes, req.scratch_bytes, storage_bytes, req.engine_state_bytes,
           frames_len / frame_bytes);
    boxes = alloc(sizeof(QbBox) * (req.max_boxes + 1u), 16u);

    for (k = 0; k < frames_len / frame_bytes; k++) {
        const uint8_t *f = frames + k * frame_bytes;
        QbEgoPose pose;
        /* The Rust firmware's schedule: detection every frame, the others in turn. */
        uint32_t mask = QB_HEAD_DET | ((uint32_t)QB_HEAD_MAP << (k % 3u));
        /* The minimal loop: inputs and pose, run, decode. */
        for (i = 0; i < QUADBEV_WARP_FIRST_INPUT; i++) {
            if (is_pixels[i]) {
                /* A camera input: the file holds pixel - 128; a camera gives pixels. */
                size_t j;
                for (j = 0; j < in_bytes[i]; j++) {
                    pixels[j] = (uint8_t)(f[j] ^ 0x80u);
                }
                check(qb_engine_set_pixels(engine, i, pixels, in_bytes[i]), "qb_engine_set_pixels");
            } else {
                check(qb_engine_set_input(engine, i, f, in_bytes[i]), "qb_engine_set_input");
            }
            f += in_bytes[i];
        }
        pose.x = le_f32(f);
        pose.y = le_f32(f + 4);
        pose.yaw = le_f32(f + 8);
        check(qb_engine_set_ego_pose(engine, pose), "qb_engine_set_ego_pose");
        check(qb_engine_run(engine, mask), "qb_engine_run");
        check(qb_engine_decode(engine, &rep), "qb_engine_decode");
        check(qb_engine_report_line(engine, line, sizeof line, &n), "qb_engine_report_line");
        printf("%s\n", line);
        check(qb_engine_boxes(engine, boxes, req.max_boxes + 1u, &n), "qb_engine_boxes");
        count = n;
        printf("boxes frame=%" PRIu64 " count=%" PRIu64 "\n", k, count);
        for (i = 0; i < n && i < 5u; i++) {
            const QbBox *b = &boxes[i];
            printf("box frame=%" PRIu64 " i=%u class=%u score=%.4f center=%.3f,%.3f,%.3f "
                   "size=%.3f,%.3f,%.3f yaw=%.4f vel=%.3f,%.3f cell=%u\n",
                   k, i, b->class_id, (double)b->score, (double)b->center[0],
                   (double)b->center[1], (double)b->center[2], (double)b->size[0],
                   (double)b->size[1], (double)b->size[2], (double)b->yaw,
                   (double)b->velocity[0], (double)b->velocity[1], b->cell);
        }
    }
    check(qb_engine_release(engine), "qb_engine_release");
    check(qb_model_release(model), "qb_model_release");
    free(boxes);
    free(pixels);
    free(state);
    free(scratch);
    free(arena);
    free(storage);
    free(frames);
    free(blob);
    return 0;
}
