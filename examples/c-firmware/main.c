/*
 * The C firmware example: the QuadBEV engine through its C API (quadbev.h) on a Cortex-M7
 * (QEMU mps2-an500), over memory reserved statically from the model's constants (model.h),
 * running the case's frames (case.h, blob.qbev, frames.bin) on the Rust firmware's schedule
 * (detection every frame, map, lane and occupancy in rotation) and printing, per frame, the
 * Rust firmware's report line (formatted here from the QbFrameReport numbers, and checked
 * against the library's own line). Exit codes: 0 done, 2 an API error, 3 a fault, 4 the two
 * report lines differ, 5 model.h's sizes are not the library's.
 */
#include <stddef.h>
#include <stdint.h>

#include "case.h"
#include "model.h"
#include "quadbev.h"
#include "semihosting.h"

extern const uint8_t qb_case_blob[], qb_case_blob_end[];
extern const uint8_t qb_case_frames[], qb_case_frames_end[];
extern uint32_t _ebss, _stack_top;
extern volatile uint32_t systick_wraps;

/* Everything the engine uses, reserved at build time from model.h. */
static uint8_t arena[QUADBEV_ARENA_BYTES] __attribute__((aligned(QUADBEV_ARENA_ALIGN)));
static int16_t scratch[QUADBEV_SCRATCH_BYTES / 2u + 1u];
static uint8_t model_storage[QUADBEV_MODEL_STORAGE_BYTES] __attribute__((aligned(QB_STATE_ALIGN)));
static uint8_t engine_state[QUADBEV_ENGINE_STATE_BYTES] __attribute__((aligned(QB_STATE_ALIGN)));

static const size_t input_bytes[QB_CASE_EMBEDDED] = QB_CASE_INPUT_BYTES;

/* ---- text output without a C library ---- */

static char line[1600];
static size_t at;

static void put_str(const char *s) {
    while (*s != '\0' && at + 1u < sizeof line) {
        line[at++] = *s++;
    }
}

static void put_u64(uint64_t v) {
    char d[21];
    int n = 0;
    do {
        d[n++] = (char)('0' + (int)(v % 10u));
        v /= 10u;
    } while (v != 0u);
    while (n > 0 && at + 1u < sizeof line) {
        line[at++] = d[--n];
    }
}

static void put_hex16(uint64_t v) {
    int i;
    for (i = 15; i >= 0 && at + 1u < sizeof line; i--) {
        line[at++] = "0123456789abcdef"[(v >> (4 * i)) & 0xFu];
    }
}

static void flush(void) {
    line[at++] = '\n';
    line[at] = '\0';
    sh_write(line);
    at = 0;
}

static void fail(const char *what, QbStatus s) {
    at = 0;
    put_str("error=");
    put_str(what);
    put_str(" code=");
    put_u64((uint64_t)(uint32_t)s);
    put_str(" msg=");
    put_str(qb_error_message(s));
    flush();
    sh_exit(2);
}

#define CHECK(call)                                                                          \
    do {                                                                                     \
        QbStatus st_ = (call);                                                               \
        if (st_ != QB_OK) {                                                                  \
            fail(#call, st_);                                                                \
        }                                                                                    \
    } while (0)

/* ---- SysTick instruction clock (with -icount shift=0 one tick is 40 instructions) ---- */

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_RELOAD 0x00FFFFFFu

static void clock_start(void) {
    SYST_RVR = SYST_RELOAD;
    SYST_CVR = 0;
    SYST_CSR = 7u; /* core clock, interrupt, enable */
    while (SYST_CVR == 0u) {
    }
}

static uint64_t ticks(void) {
    for (;;) {
        uint32_t w0 = systick_wraps;
        uint32_t cur = SYST_CVR;
        uint32_t w1 = systick_wraps;
        if (w0 == w1) {
            return (uint64_t)w0 * (SYST_RELOAD + 1u) + (SYST_RELOAD - cur);
        }
    }
}

/* ---- stack painting: the lowest overwritten word after the run is the stack's peak ---- */

#define PAINT 0x5A5AA5A5u

static void paint_stack(void) {
    uintptr_t sp;
    uint32_t *p = &_ebss;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    while ((uintptr_t)p + 256u < sp) {
        *p++ = PAINT;
    }
}

static size_t stack_peak(void) {
    uint32_t *p = &_ebss;
    while (p < &_stack_top && *p == PAINT) {
        p++;
    }
    return (size_t)((uintptr_t)&_stack_top - (uintptr_t)p);
}

/* ---- the report line of a frame, from the report's numbers ---- */

static void put_latest(const char *key, const QbLatest *l) {
    put_str(key);
    if (l->valid == 0u) {
        put_str("-");
        return;
    }
    put_u64(l->frame);
    put_str(":");
    put_u64(l->count);
    put_str(":");
    put_hex16(l->digest);
}

static void put_report(const QbFrameReport *r) {
    uint32_t k;
    int first = 1;
    put_str("frame=");
    put_u64(r->frame);
    put_str(" mask=");
    put_u64(r->mask);
    put_str(" out=");
    for (k = 0; k < r->output_count && k < QB_MAX_OUTPUTS; k++) {
        if (((r->ran >> k) & 1u) == 0u) {
            continue;
        }
        if (!first) {
            put_str(",");
        }
        first = 0;
        put_u64(k);
        put_str(":");
        put_hex16(r->digests[k]);
    }
    put_latest(" det=", &r->det);
    put_latest(" map=", &r->map);
    put_latest(" lane=", &r->lane);
    put_latest(" occ=", &r->occ);
}

static float le_f32(const uint8_t *b) {
    union {
        uint32_t u;
        float f;
    } v;
    v.u = (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 | (uint32_t)b[3] << 24;
    return v.f;
}

static int same(const char *a, const char *b) {
    while (*a != '\0' && *a == *b) {
        a++;
        b++;
    }
    return *a == *b;
}

int main(void) {
    QbModel *model = NULL;
    QbEngine *engine = NULL;
    QbRequirements req;
    QbFrameReport rep;
    QbWarpConfig warp;
    size_t need = 0, n = 0;
    uint32_t k, i;
    uint64_t t_all, t0, t1, size_ticks;
    static char lib_line[1600];
    const size_t blob_len = (size_t)(qb_case_blob_end - qb_case_blob);

    paint_stack();
    clock_start();
    if ((size_t)(qb_case_frames_end - qb_case_frames) != QB_CASE_FRAMES * QB_CASE_FRAME_BYTES) {
        fail("frames.bin size", QB_ERR_INVALID_ARGUMENT);
    }

    /* The storage the library asks for (a firmware with model.h does not need the call: it
     * checks the blob a first time; here it proves model.h's number, below). */
    t0 = ticks();
    CHECK(qb_model_storage_size(qb_case_blob, blob_len, &need));
    t1 = ticks();
    size_ticks = t1 - t0;
    if (need > sizeof model_storage) {
        fail("model storage", QB_ERR_BUFFER_TOO_SMALL);
    }

    /* 1. Load and check the blob in place, over the statically reserved model storage. */
    t0 = ticks();
    CHECK(qb_model_load(qb_case_blob, blob_len, model_storage, sizeof model_storage, &model));
    t1 = ticks();

    /* 2. The engine over the static arena, scratch and state (checked against the model). */
    CHECK(qb_model_requirements(model, &req));
    /* The host's constants (model.h) are exactly what the library asks for on this target. */
    if (need != QUADBEV_MODEL_STORAGE_BYTES || req.engine_state_bytes != QUADBEV_ENGINE_STATE_BYTES ||
        req.arena_bytes != QUADBEV_ARENA_BYTES || req.arena_align != QUADBEV_ARENA_ALIGN ||
        req.scratch_bytes != QUADBEV_SCRATCH_BYTES) {
        sh_write("error=model.h constants differ from qb_model_requirements\n");
        return 5;
    }
    warp.first_input = QUADBEV_WARP_FIRST_INPUT;
    warp.slots = QUADBEV_HISTORY;
    warp.x_min = QUADBEV_WARP_X_MIN;
    warp.y_min = QUADBEV_WARP_Y_MIN;
    warp.cell = QUADBEV_WARP_CELL;
    warp.nx = QUADBEV_WARP_NX;
    warp.ny = QUADBEV_WARP_NY;
    CHECK(qb_engine_init(model, &warp, arena, sizeof arena, scratch, sizeof scratch, engine_state,
                         sizeof engine_state, &engine));
    put_str("case=" QB_CASE_NAME " arena=");
    put_u64(req.arena_bytes);
    put_str(" scratch=");
    put_u64(req.scratch_bytes);
    put_str(" model_storage=");
    put_u64(need);
    put_str(" engine_state=");
    put_u64(req.engine_state_bytes);
    put_str(" blob=");
    put_u64(blob_len);
    put_str(" frames=");
    put_u64(QB_CASE_FRAMES);
    put_str(" load_ticks=");
    put_u64(t1 - t0);
    put_str(" size_ticks=");
    put_u64(size_ticks);
    flush();

    /* 3. The frames: inputs and pose, run with the head mask, decode, report. */
    t_all = ticks();
    for (k = 0; k < QB_CASE_FRAMES; k++) {
        const uint8_t *f = qb_case_frames + (size_t)k * QB_CASE_FRAME_BYTES;
        QbEgoPose pose;
        uint32_t mask = QB_HEAD_DET | ((uint32_t)QB_HEAD_MAP << (k % 3u));
        uint64_t t_run;
        for (i = 0; i < QB_CASE_EMBEDDED; i++) {
            CHECK(qb_engine_set_input(engine, i, f, input_bytes[i]));
            f += input_bytes[i];
        }
        pose.x = le_f32(f);
        pose.y = le_f32(f + 4);
        pose.yaw = le_f32(f + 8);
        CHECK(qb_engine_set_ego_pose(engine, pose));
        t0 = ticks();
        CHECK(qb_engine_run(engine, mask));
        t_run = ticks();
        CHECK(qb_engine_decode(engine, &rep));
        t1 = ticks();
        put_report(&rep);
        line[at] = '\0';
        CHECK(qb_engine_report_line(engine, lib_line, sizeof lib_line, &n));
        if (!same(line, lib_line)) {
            flush();
            sh_write(lib_line);
            sh_write("\nerror=report lines differ\n");
            return 4;
        }
        flush();
        if (rep.det.valid != 0u) {
            /* The boxes themselves (a caller array of plain structs). */
            static QbBox boxes[QB_MAX_BOXES];
            CHECK(qb_engine_boxes(engine, boxes, QB_MAX_BOXES, &n));
            put_str("boxes=");
            put_u64(k);
            put_str(" count=");
            put_u64(n);
            if (n > 0u) {
                put_str(" first_class=");
                put_u64(boxes[0].class_id);
                put_str(" first_cell=");
                put_u64(boxes[0].cell);
            }
            flush();
        }
        put_str("frame_ticks=");
        put_u64(k);
        put_str(" infer=");
        put_u64(t_run - t0);
        put_str(" total=");
        put_u64(t1 - t0);
        flush();
    }
    t1 = ticks();

    CHECK(qb_engine_release(engine));
    CHECK(qb_model_release(model));
    put_str("summary variant=c frames=");
    put_u64(QB_CASE_FRAMES);
    put_str(" stack_peak=");
    put_u64(stack_peak());
    put_str(" stack_room=");
    put_u64((uintptr_t)&_stack_top - (uintptr_t)&_ebss);
    put_str(" total_ticks=");
    put_u64(t1 - t_all);
    flush();
    return 0;
}
