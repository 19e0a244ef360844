/* The two POSIX services the standalone program needs and Fortran lacks
 * (asph_checkpoint_io.f90, asphpm.f90):
 *  - fsync of a file or directory by path: a checkpoint is durable before it replaces
 *    the previous one, and the renames are durable after;
 *  - SIGTERM/SIGINT caught into a flag: the run finishes its step, checkpoints and
 *    exits (docs/restart.md), instead of dying in the middle of a step. */
#include <fcntl.h>
#include <signal.h>
#include <unistd.h>

static volatile sig_atomic_t caught = 0;

static void on_signal(int sig) { caught = sig; }

int asph_fsync_path(const char *path)
{
    int fd = open(path, O_RDONLY);
    if (fd < 0)
        return -1;
    int rc = fsync(fd);
    close(fd);
    return rc;
}

void asph_catch_stop_signals(void)
{
    struct sigaction sa;
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sa.sa_flags = SA_RESTART;
    sigaction(SIGTERM, &sa, 0);
    sigaction(SIGINT, &sa, 0);
}

/* The signal caught (15 SIGTERM, 2 SIGINT), or 0. */
int asph_stop_signal(void) { return caught; }
