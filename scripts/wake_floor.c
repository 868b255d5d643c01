/*
 * The floor under one hop of the pipeline on this machine: how long a process
 * blocked on a wake-up takes to run after another process stamps and wakes it,
 * with no iceoryx2 in between. Two wake-ups: a futex in shared memory, and a
 * unix datagram socket (what iceoryx2 0.10's default event uses under its
 * WaitSet). 5000 wake-ups, one every 100 us, like a deciding tick.
 *
 *   cc -O2 -o /tmp/wake_floor scripts/wake_floor.c
 *   /tmp/wake_floor MODE CONSUMER_CPU PRODUCER_CPU FIFO_PRIORITY
 *     MODE 0 = futex, 1 = unix datagram; FIFO_PRIORITY 0 = normal scheduling
 *     (as root; the consumer gets FIFO_PRIORITY + 1, so a wake-up preempts
 *     the waker as pipeline.chain_fifo_priority arranges).
 *   for m in 0 1; do for p in 0 50; do /tmp/wake_floor $m 1 1 $p; done; done
 *
 * Prints the wake-up latency (stamp before the wake to stamp after the
 * wait returns) p50 / p90 / p99 in microseconds. docs/performance.md quotes it.
 */
#define _GNU_SOURCE
#include <linux/futex.h>
#include <sched.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/mman.h>
#include <sys/socket.h>
#include <sys/syscall.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#define N 5000

struct shared {
    _Atomic uint32_t seq;
    _Atomic uint64_t stamp;
    uint64_t count;
    uint64_t latency_ns[N];
};

static uint64_t now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint64_t)t.tv_sec * 1000000000ull + (uint64_t)t.tv_nsec;
}

static void pin(int cpu) {
    cpu_set_t s;
    CPU_ZERO(&s);
    CPU_SET(cpu, &s);
    if (sched_setaffinity(0, sizeof s, &s) != 0) perror("sched_setaffinity");
}

static void fifo(int priority) {
    struct sched_param p = {.sched_priority = priority};
    if (priority > 0 && sched_setscheduler(0, SCHED_FIFO, &p) != 0) perror("SCHED_FIFO");
}

static int by_value(const void *a, const void *b) {
    uint64_t x = *(const uint64_t *)a, y = *(const uint64_t *)b;
    return x < y ? -1 : x > y;
}

int main(int argc, char **argv) {
    if (argc != 5) {
        fprintf(stderr, "usage: %s MODE CONSUMER_CPU PRODUCER_CPU FIFO_PRIORITY\n", argv[0]);
        return 2;
    }
    int mode = atoi(argv[1]), consumer_cpu = atoi(argv[2]), producer_cpu = atoi(argv[3]);
    int priority = atoi(argv[4]);
    struct shared *s = mmap(0, sizeof *s, PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0);
    int sv[2];
    if (s == MAP_FAILED || socketpair(AF_UNIX, SOCK_DGRAM, 0, sv) != 0) return 1;
    pid_t child = fork();
    if (child == 0) {
        pin(consumer_cpu);
        fifo(priority > 0 ? priority + 1 : 0);
        uint32_t last = 0;
        uint64_t i = 0;
        /* Until the producer's last wake-up: two wake-ups in one wait count once. */
        while (last < N && i < N) {
            if (mode == 0) {
                while (atomic_load(&s->seq) == last)
                    syscall(SYS_futex, &s->seq, FUTEX_WAIT, last, 0, 0, 0);
            } else {
                char b;
                if (recv(sv[1], &b, 1, 0) != 1) break;
            }
            uint64_t t = now_ns();
            last = atomic_load(&s->seq);
            s->latency_ns[i++] = t - atomic_load(&s->stamp);
        }
        s->count = i;
        _exit(0);
    }
    pin(producer_cpu);
    fifo(priority);
    usleep(100000);
    for (int i = 0; i < N; i++) {
        uint64_t deadline = now_ns() + 100000;
        while (now_ns() < deadline) {
            struct timespec ts = {0, 50000};
            nanosleep(&ts, 0);
        }
        atomic_store(&s->stamp, now_ns());
        atomic_fetch_add(&s->seq, 1);
        if (mode == 0)
            syscall(SYS_futex, &s->seq, FUTEX_WAKE, 1, 0, 0, 0);
        else if (send(sv[0], "x", 1, 0) != 1)
            perror("send");
    }
    waitpid(child, 0, 0);
    uint64_t n = s->count;
    if (n == 0) return 1;
    qsort(s->latency_ns, n, sizeof s->latency_ns[0], by_value);
    printf("%s, consumer CPU %d, producer CPU %d, FIFO %d: p50 %.1f us, p90 %.1f, p99 %.1f (%llu wake-ups)\n",
           mode ? "unix datagram" : "futex", consumer_cpu, producer_cpu, priority,
           s->latency_ns[n / 2] / 1e3, s->latency_ns[n * 9 / 10] / 1e3,
           s->latency_ns[n * 99 / 100] / 1e3, (unsigned long long)n);
    return 0;
}
