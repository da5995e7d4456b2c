/*
 * A QEMU TCG plugin that counts executed guest instructions (every translated block adds its
 * instruction count inline when it runs) and prints the total to stderr when QEMU exits.
 * Cross-checks the firmware's SysTick instruction counts (README `## Firmware`).
 *
 * Debian ships no qemu-plugin.h, so the few declarations of QEMU's plugin API (version 1, as
 * in QEMU 7.2) that this plugin uses are written out below.
 *
 *   gcc -O2 -shared -fPIC -o target/qemu-insn-count.so tools/qemu-insn-count.c
 *   qemu-system-arm ... -plugin target/qemu-insn-count.so -kernel ELF </dev/null
 */
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

typedef uint64_t qemu_plugin_id_t;
typedef struct qemu_info_t qemu_info_t;
struct qemu_plugin_tb;
enum qemu_plugin_op { QEMU_PLUGIN_INLINE_ADD_U64 };

typedef void (*qemu_plugin_vcpu_tb_trans_cb_t)(qemu_plugin_id_t id, struct qemu_plugin_tb *tb);

extern void qemu_plugin_register_vcpu_tb_trans_cb(qemu_plugin_id_t id,
                                                  qemu_plugin_vcpu_tb_trans_cb_t cb);
extern size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb *tb);
extern void qemu_plugin_register_vcpu_tb_exec_inline(struct qemu_plugin_tb *tb,
                                                     enum qemu_plugin_op op, void *ptr,
                                                     uint64_t imm);

typedef void (*qemu_plugin_udata_cb_t)(qemu_plugin_id_t id, void *userdata);
extern void qemu_plugin_register_atexit_cb(qemu_plugin_id_t id, qemu_plugin_udata_cb_t cb,
                                           void *userdata);

__attribute__((visibility("default"))) int qemu_plugin_version = 1;

static uint64_t executed;

static void on_translate(qemu_plugin_id_t id, struct qemu_plugin_tb *tb)
{
    (void)id;
    qemu_plugin_register_vcpu_tb_exec_inline(tb, QEMU_PLUGIN_INLINE_ADD_U64, &executed,
                                             qemu_plugin_tb_n_insns(tb));
}

static int reported;

/* Runs when the QEMU process exits (also on a semihosting exit), once. */
__attribute__((destructor)) static void report(void)
{
    if (reported)
        return;
    reported = 1;
    fprintf(stderr, "qemu-insn-count: %llu instructions\n", (unsigned long long)executed);
}

/* User mode (qemu-aarch64): the guest's exit_group leaves with _exit, which runs no
 * destructor; QEMU calls the plugin's exit callback first. */
static void on_exit_cb(qemu_plugin_id_t id, void *userdata)
{
    (void)id;
    (void)userdata;
    report();
}

__attribute__((visibility("default"))) int qemu_plugin_install(qemu_plugin_id_t id,
                                                               const qemu_info_t *info,
                                                               int argc, char **argv)
{
    (void)info;
    (void)argc;
    (void)argv;
    qemu_plugin_register_vcpu_tb_trans_cb(id, on_translate);
    qemu_plugin_register_atexit_cb(id, on_exit_cb, NULL);
    return 0;
}
