/* ocra_eval_mt: a batched evaluation split over persistent worker threads.

   A Python thread pool costs a thread wake-up per call (measured: about 70 us on a 2-core VM,
   12 % of an 8,192-configuration evaluation). Here each worker is a pthread that, after a job,
   spins for about a millisecond waiting for the next one before it sleeps on a condition
   variable; the calling thread takes the first share itself. Calls are serialised by a mutex
   (two Python threads may call at once). After fork the child has no workers: a pthread_atfork
   handler resets the pool, and the child starts its own on first use. */
#include <pthread.h>

#include "ocra.h"
#if defined(__x86_64__) || defined(__i386__)
#define CPU_PAUSE() __builtin_ia32_pause()
#else
#define CPU_PAUSE() ((void)0)
#endif
#define POOL_MAX 16
#define POOL_SPINS 20000  /* pause instructions (~1 ms) before a worker sleeps */

typedef struct {
    const Robot* R; int n; const double *q, *tgt; int ts; double *f, *g, *terms;
} EvalJob;

static EvalJob pool_job[POOL_MAX];
static int pool_seq[POOL_MAX], pool_done[POOL_MAX], pool_sleeping[POOL_MAX];
static int pool_workers = 0, pool_fork_hook = 0;
static pthread_mutex_t pool_mu = PTHREAD_MUTEX_INITIALIZER, pool_call_mu = PTHREAD_MUTEX_INITIALIZER;
static pthread_cond_t pool_cv[POOL_MAX];

static void pool_child_after_fork(void) {
    pthread_mutex_t m = PTHREAD_MUTEX_INITIALIZER;
    int i;
    pool_mu = m; pool_call_mu = m;
    pool_workers = 0;
    for (i = 0; i < POOL_MAX; i++) { pool_seq[i] = pool_done[i] = pool_sleeping[i] = 0; }
}

static void* pool_main(void* arg) {
    const int w = (int)(size_t)arg;
    int seen = 0;
    for (;;) {
        int spins = 0;
        while (__atomic_load_n(&pool_seq[w], __ATOMIC_ACQUIRE) == seen) {
            if (++spins < POOL_SPINS) { CPU_PAUSE(); continue; }
            pthread_mutex_lock(&pool_mu);
            pool_sleeping[w] = 1;
            while (__atomic_load_n(&pool_seq[w], __ATOMIC_ACQUIRE) == seen) pthread_cond_wait(&pool_cv[w], &pool_mu);
            pool_sleeping[w] = 0;
            pthread_mutex_unlock(&pool_mu);
            spins = 0;
        }
        seen = __atomic_load_n(&pool_seq[w], __ATOMIC_ACQUIRE);
        const EvalJob* j = &pool_job[w];
        ocra_eval(j->R, j->n, j->q, j->tgt, j->ts, j->f, j->g, j->terms);
        __atomic_store_n(&pool_done[w], seen, __ATOMIC_RELEASE);
    }
    return 0;
}

/* ocra_eval over `threads` threads (the caller and threads - 1 workers), shares in whole BLOCKs.
   Returns the number of threads used. */
OCRA_API int ocra_eval_mt(const Robot* R, int N, const double* q, const double* tgt, int tgt_stride, double* f, double* g, double* terms,
                 int threads) {
    int t, a, seqs[POOL_MAX];
    const size_t n = R->dof;
    if (threads > POOL_MAX) threads = POOL_MAX;
    if (threads < 2 || N < 2 * BLOCK) { ocra_eval(R, N, q, tgt, tgt_stride, f, g, terms); return 1; }
    pthread_mutex_lock(&pool_call_mu);
    if (!pool_fork_hook) { pthread_atfork(0, 0, pool_child_after_fork); pool_fork_hook = 1; }
    while (pool_workers < threads - 1) {
        pthread_t th;
        pthread_cond_init(&pool_cv[pool_workers], 0);
        if (pthread_create(&th, 0, pool_main, (void*)(size_t)pool_workers) != 0) break;
        pthread_detach(th);
        pool_workers++;
    }
    if (threads > pool_workers + 1) threads = pool_workers + 1;
    /* shares: block-aligned; share 0 (the caller's) first */
    int blocks = N / BLOCK, start[POOL_MAX + 1];
    for (t = 0; t <= threads; t++) start[t] = (int)((long)blocks * t / threads) * BLOCK;
    start[threads] = N;
    for (t = 1; t < threads; t++) {
        const int w = t - 1;
        a = start[t];
        EvalJob j = {R, start[t + 1] - a, q + a * n, tgt + (size_t)a * tgt_stride, tgt_stride, f + a, g + a * n,
                     terms ? terms + (size_t)a * TERMS_SIZE : 0};
        pool_job[w] = j;
        pthread_mutex_lock(&pool_mu);
        seqs[w] = pool_seq[w] + 1;
        __atomic_store_n(&pool_seq[w], seqs[w], __ATOMIC_RELEASE);
        if (pool_sleeping[w]) pthread_cond_signal(&pool_cv[w]);
        pthread_mutex_unlock(&pool_mu);
    }
    ocra_eval(R, start[1], q, tgt, tgt_stride, f, g, terms);
    for (t = 1; t < threads; t++)
        while (__atomic_load_n(&pool_done[t - 1], __ATOMIC_ACQUIRE) != seqs[t - 1]) CPU_PAUSE();
    pthread_mutex_unlock(&pool_call_mu);
    return threads;
}
