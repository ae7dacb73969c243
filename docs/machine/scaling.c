/* How this machine scales from one thread to two, for work of three kinds
 * (BENCHMARKS.md, sessions 35 and 36): a floating-point loop on registers,
 * and a read-modify-write pass over WORDS doubles per thread (512 KiB fits
 * a core's L2, 8 MiB two threads' L3, 32 MiB neither). Each round times one
 * thread doing the work once, then two threads each doing it once, and
 * prints 2 x one / two.
 *
 *   gcc -O3 -march=native -pthread docs/machine/scaling.c -o /tmp/scaling
 *   /tmp/scaling ROUNDS WORDS      # e.g. 4 65536, 4 1048576, 3 4194304
 */
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static long words;
static volatile double sink;

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}

static void *registers(void *unused) {
    (void)unused;
    double acc[32] = {0};
    for (long i = 0; i < 40000000; i++)
        for (int k = 0; k < 32; k++) acc[k] = acc[k] * 0.9999999 + 1e-9;
    double s = 0;
    for (int k = 0; k < 32; k++) s += acc[k];
    sink = s;
    return NULL;
}

static void *memory(void *buffer) {
    double *x = buffer, s = 0;
    for (int r = 0; r < 300; r++)
        for (long i = 0; i < words; i++) {
            s += x[i];
            x[i] = s * 1e-9;
        }
    sink = s;
    return NULL;
}

static double both(void *(*f)(void *), void *a, void *b) {
    pthread_t ta, tb;
    double t0 = now();
    pthread_create(&ta, NULL, f, a);
    pthread_create(&tb, NULL, f, b);
    pthread_join(ta, NULL);
    pthread_join(tb, NULL);
    return now() - t0;
}

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: %s ROUNDS WORDS\n", argv[0]);
        return 2;
    }
    int rounds = atoi(argv[1]);
    words = atol(argv[2]);
    double *b1 = calloc(words, sizeof(double)), *b2 = calloc(words, sizeof(double));
    if (!b1 || !b2) return 1;
    for (int r = 0; r < rounds; r++) {
        double t0 = now();
        registers(NULL);
        double one_r = now() - t0, two_r = both(registers, NULL, NULL);
        t0 = now();
        memory(b1);
        double one_m = now() - t0, two_m = both(memory, b1, b2);
        printf("registers: one %.3f s, two %.3f s, x%.3f | %ld doubles each: one %.3f s, two %.3f s, x%.3f\n",
               one_r, two_r, 2 * one_r / two_r, words, one_m, two_m, 2 * one_m / two_m);
        fflush(stdout);
    }
    return 0;
}
