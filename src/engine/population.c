/* Double DQN (Witte, sections 3 and 5.1) for each agent of a population: the per-step kernels of the native
 * engine (src/engine/native.py); src/engine/loop.py owns the loop over steps, the environments and the episode
 * bookkeeping.
 *
 * Each kernel loops over the running agents and works on agent i's rows only, with the same
 * operations in the same order whatever the population, so an agent's numbers do not depend on
 * the other members. Activations are feature-major, act[feature * width + sample], and samples
 * are processed in blocks of LANES, one vector value each. The weight gradients of a layer with a multiple of
 * LANES units are summed sample by sample, vectors across its units (gradient_by_samples); those of other layers
 * per lane of a block and then across the lanes (gradient).
 *
 * Compiled on first use by src/engine/kernels.py.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define LANES 16

/* Denormals are flushed to zero, as in TensorFlow's CPU kernels (and far faster than microcode assists);
 * each kernel sets the flag on entry and restores the caller's on exit. */
#if defined(__x86_64__) || defined(__i386__)
#include <xmmintrin.h>
typedef unsigned int fp_state;
static inline fp_state flush_denormals(void) {
    fp_state saved = _mm_getcsr();
    _mm_setcsr(saved | 0x8040); /* FTZ | DAZ */
    return saved;
}
static inline void restore_fp(fp_state saved) { _mm_setcsr(saved); }
#elif defined(__aarch64__)
typedef uint64_t fp_state;
static inline fp_state flush_denormals(void) {
    fp_state saved;
    __asm__ volatile("mrs %0, fpcr" : "=r"(saved));
    __asm__ volatile("msr fpcr, %0" : : "r"(saved | (1ull << 24))); /* FZ */
    return saved;
}
static inline void restore_fp(fp_state saved) { __asm__ volatile("msr fpcr, %0" : : "r"(saved)); }
#else
typedef int fp_state;
static inline fp_state flush_denormals(void) { return 0; }
static inline void restore_fp(fp_state saved) { (void)saved; }
#endif

/* ---- counter-based random numbers: a value depends only on (seed, stream, counter, index) ----
 * Philox4x32-10 (Salmon et al., SC'11): a keyed bijection of 128-bit blocks. The key is the 64-bit seed, the
 * input block is (index / 4, counter low, counter high, stream), and value number index is word index % 4 of
 * its output. Distinct (stream, counter, index / 4) of one seed are distinct blocks, so no two draws of an agent
 * share an output word, and different seeds are different permutations: streams cannot overlap. */

typedef struct {
    uint32_t key[2];     /* the seed */
    uint32_t counter[3]; /* counter low, counter high, stream */
} RandomStream;

static inline RandomStream stream_of(uint64_t seed, uint64_t stream, uint64_t counter) {
    return (RandomStream){{(uint32_t)seed, (uint32_t)(seed >> 32)},
                          {(uint32_t)counter, (uint32_t)(counter >> 32), (uint32_t)stream}};
}

/* Values 4 * block to 4 * block + 3 of a stream: Philox4x32-10 of (block, counter, stream) under the seed. */
static inline void philox_block(RandomStream s, uint32_t block, uint32_t out[4]) {
    uint32_t c0 = block, c1 = s.counter[0], c2 = s.counter[1], c3 = s.counter[2], k0 = s.key[0], k1 = s.key[1];
    for (int round = 0; round < 10; round++) {
        uint64_t p0 = (uint64_t)0xD2511F53u * c0, p1 = (uint64_t)0xCD9E8D57u * c2;
        c0 = (uint32_t)(p1 >> 32) ^ c1 ^ k0;
        c1 = (uint32_t)p1;
        c2 = (uint32_t)(p0 >> 32) ^ c3 ^ k1;
        c3 = (uint32_t)p0;
        k0 += 0x9E3779B9u;
        k1 += 0xBB67AE85u;
    }
    out[0] = c0, out[1] = c1, out[2] = c2, out[3] = c3;
}

/* philox_block of the 8 blocks from `first`, words interleaved as the stream's values: out[4 * b + w] is word w of
 * block first + b. The 32-bit words ride in 64-bit lanes, so that each product is one lane's. */
typedef uint64_t words8 __attribute__((vector_size(64)));
typedef uint32_t halves8 __attribute__((vector_size(32)));
typedef uint32_t halves16 __attribute__((vector_size(64)));
#ifdef __AVX512F__
#include <immintrin.h>
static inline words8 products(words8 words, uint32_t m) { /* the 64-bit products of 32-bit lanes, one instruction */
    return (words8)_mm512_mul_epu32((__m512i)words, _mm512_set1_epi64(m));
}
#else
static inline words8 products(words8 words, uint32_t m) { return words * m; }
#endif
static inline void philox_blocks8(RandomStream s, uint32_t first, uint32_t out[32]) {
    const words8 low = (words8){0} + 0xFFFFFFFFu;
    words8 c0 = (words8){0, 1, 2, 3, 4, 5, 6, 7} + first, c1 = (words8){0} + s.counter[0];
    words8 c2 = (words8){0} + s.counter[1], c3 = (words8){0} + s.counter[2];
    uint32_t k0 = s.key[0], k1 = s.key[1];
    for (int round = 0; round < 10; round++) {
        words8 p0 = products(c0, 0xD2511F53u), p1 = products(c2, 0xCD9E8D57u);
        c0 = (p1 >> 32) ^ c1 ^ k0;
        c1 = p1 & low;
        c2 = (p0 >> 32) ^ c3 ^ k1;
        c3 = p0 & low;
        k0 += 0x9E3779B9u;
        k1 += 0xBB67AE85u;
    }
    halves8 w0 = __builtin_convertvector(c0, halves8), w1 = __builtin_convertvector(c1, halves8);
    halves8 w2 = __builtin_convertvector(c2, halves8), w3 = __builtin_convertvector(c3, halves8);
    halves16 w01 = __builtin_shufflevector(w0, w1, 0, 8, 1, 9, 2, 10, 3, 11, 4, 12, 5, 13, 6, 14, 7, 15);
    halves16 w23 = __builtin_shufflevector(w2, w3, 0, 8, 1, 9, 2, 10, 3, 11, 4, 12, 5, 13, 6, 14, 7, 15);
    words8 pairs01, pairs23; /* (word 0, word 1) and (word 2, word 3) of each block, as one 64-bit lane */
    memcpy(&pairs01, &w01, sizeof pairs01);
    memcpy(&pairs23, &w23, sizeof pairs23);
    words8 first4 = __builtin_shufflevector(pairs01, pairs23, 0, 8, 1, 9, 2, 10, 3, 11);
    words8 last4 = __builtin_shufflevector(pairs01, pairs23, 4, 12, 5, 13, 6, 14, 7, 15);
    memcpy(out, &first4, sizeof first4);
    memcpy(out + 16, &last4, sizeof last4);
}

/* Values 0 to n - 1 of a stream, eight blocks (32 values) at a time. */
static inline void stream_bits(RandomStream s, int64_t n, uint32_t *out) {
    for (int64_t at = 0; at < n; at += 32) {
        uint32_t words[32];
        philox_blocks8(s, (uint32_t)(at / 4), words);
        memcpy(out + at, words, sizeof(uint32_t) * (size_t)(n - at < 32 ? n - at : 32));
    }
}

/* An integer in [0, high) from 32 random bits: multiply-shift, bias at most 2^-32. */
static inline int64_t scaled(uint32_t bits, int64_t high) { return (int64_t)(((uint64_t)bits * (uint64_t)high) >> 32); }

void random_bits(const uint64_t *seeds, int64_t n, int64_t stream, const int64_t *counters, int64_t size,
                 uint32_t *out) {
    for (int64_t row = 0; row < n; row++)
        stream_bits(stream_of(seeds[row], (uint64_t)stream, (uint64_t)counters[row]), size, out + row * size);
}

/* ---- the Q-network: dense ReLU layers, linear output; per layer W[in][out] row-major, then b[out] ---- */

typedef struct {
    int64_t n_layers;
    const int64_t *sizes; /* units per layer, input first: n_layers + 1 */
    int64_t n_params;
    int64_t n_units; /* sum of sizes: the rows of an activation buffer */
} Net;

/* LANES floats as one value, held as PARTS hardware vectors (GCC and clang vector extensions): one register with
 * AVX-512, two with AVX, four with SSE or NEON. A single vector wider than the hardware's would be kept in memory
 * by GCC, each operation loading and storing it (training measured 7-9x slower on an AVX2 CPU). Every operation
 * below is lane by lane, so the numbers do not depend on PARTS. Loaded from any float address. */
#if defined(__AVX512F__)
#define PART_LANES 16
#elif defined(__AVX__)
#define PART_LANES 8
#else
#define PART_LANES 4
#endif
#define PARTS (LANES / PART_LANES)
typedef float part __attribute__((vector_size(4 * PART_LANES), aligned(4)));
typedef int32_t part_mask __attribute__((vector_size(4 * PART_LANES), aligned(4)));
typedef struct {
    part p[PARTS];
} lanes;

static inline lanes load(const float *p) {
    lanes v;
    for (int k = 0; k < PARTS; k++) v.p[k] = *(const part *)(p + k * PART_LANES);
    return v;
}
static inline void store(float *p, lanes v) {
    for (int k = 0; k < PARTS; k++) *(part *)(p + k * PART_LANES) = v.p[k];
}
static inline lanes broadcast(float x) {
    lanes v;
    for (int k = 0; k < PARTS; k++) v.p[k] = (part){0} + x;
    return v;
}
static inline lanes zero(void) { return broadcast(0.0f); }
static inline lanes add(lanes a, lanes b) {
    for (int k = 0; k < PARTS; k++) a.p[k] += b.p[k];
    return a;
}
/* sum + c x, and sum + x y: one fused multiply-add per lane where the build contracts (as `sum += c * x`). */
static inline lanes add_scaled(lanes sum, float c, lanes x) {
    for (int k = 0; k < PARTS; k++) sum.p[k] += c * x.p[k];
    return sum;
}
static inline lanes add_product(lanes sum, lanes x, lanes y) {
    for (int k = 0; k < PARTS; k++) sum.p[k] += x.p[k] * y.p[k];
    return sum;
}
/* v where x > 0, else 0 (NaN: 0). */
static inline lanes where_positive(lanes x, lanes v) {
    for (int k = 0; k < PARTS; k++) v.p[k] = (part)((part_mask)v.p[k] & (x.p[k] > 0.0f));
    return v;
}
/* ReLU that keeps -0 and NaN: v where v is not below 0, else 0. */
static inline lanes relu_of(lanes v) {
    for (int k = 0; k < PARTS; k++) v.p[k] = (part)((part_mask)v.p[k] & ~(v.p[k] < 0.0f));
    return v;
}

/* The sum of a vector's lanes: halves added until four lanes are left. */
_Static_assert(LANES == 16, "lane_sum adds 16 lanes");
typedef float lanes8 __attribute__((vector_size(32)));
typedef float lanes4 __attribute__((vector_size(16)));
static inline float lane_sum(lanes v) {
    lanes8 low8, high8;
    memcpy(&low8, &v, sizeof low8);
    memcpy(&high8, (const char *)&v + sizeof low8, sizeof high8);
    lanes8 sum8 = low8 + high8;
    lanes4 low4, high4;
    memcpy(&low4, &sum8, sizeof low4);
    memcpy(&high4, (const char *)&sum8 + sizeof low4, sizeof high4);
    lanes4 sum4 = low4 + high4;
    return (sum4[0] + sum4[2]) + (sum4[1] + sum4[3]);
}

#if PARTS == 1
/* The sums of 16 vectors' lanes, lane m of the result being lane_sum(v[m]) bit for bit: lane_sum's tree of
 * additions, run on all 16 at once. Each step adds, for two vectors side by side, the parts that lane_sum adds
 * (lanes l and l + 8, then l and l + 4, ...): indices 16-31 are the second vector's lanes. */
#define FIRST_OF_HALVES 0, 1, 2, 3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21, 22, 23
#define SECOND_OF_HALVES 8, 9, 10, 11, 12, 13, 14, 15, 24, 25, 26, 27, 28, 29, 30, 31
#define FIRST_OF_QUARTERS 0, 1, 2, 3, 8, 9, 10, 11, 16, 17, 18, 19, 24, 25, 26, 27
#define SECOND_OF_QUARTERS 4, 5, 6, 7, 12, 13, 14, 15, 20, 21, 22, 23, 28, 29, 30, 31
#define FIRST_OF_EIGHTHS 0, 1, 4, 5, 8, 9, 12, 13, 16, 17, 20, 21, 24, 25, 28, 29
#define SECOND_OF_EIGHTHS 2, 3, 6, 7, 10, 11, 14, 15, 18, 19, 22, 23, 26, 27, 30, 31
#define EVEN_LANES 0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30
#define ODD_LANES 1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31
#define PAIR_SUM(a, b, first, second) (__builtin_shufflevector(a, b, first) + __builtin_shufflevector(a, b, second))
static inline __attribute__((always_inline)) lanes lane_sums(const lanes v[LANES]) {
    part half[8], quarter[4], eighth[2];
    for (int p = 0; p < 8; p++) half[p] = PAIR_SUM(v[2 * p].p[0], v[2 * p + 1].p[0], FIRST_OF_HALVES, SECOND_OF_HALVES);
    for (int q = 0; q < 4; q++)
        quarter[q] = PAIR_SUM(half[2 * q], half[2 * q + 1], FIRST_OF_QUARTERS, SECOND_OF_QUARTERS);
    for (int r = 0; r < 2; r++)
        eighth[r] = PAIR_SUM(quarter[2 * r], quarter[2 * r + 1], FIRST_OF_EIGHTHS, SECOND_OF_EIGHTHS);
    return (lanes){{PAIR_SUM(eighth[0], eighth[1], EVEN_LANES, ODD_LANES)}};
}
#endif

/* Tiles of several sums hide each addition's latency behind the others', as far as the registers hold them: AVX-512's
 * 32 hold a tile's 16 sums, AVX's 16 (two per sum) 4 of them, SSE's 16 (four per sum) 2. The order of the additions,
 * and so every number, is the same whatever the tile. */
#define MOST_SUMS (PARTS == 1 ? LANES : PARTS == 2 ? 4 : 2) /* sums in a tile */

/* For t < tile and the blocks b < n_blocks of LANES samples (rows width apart, blocks LANES apart): out_t = bias_t
 * (zero without bias) + sum_k coef[k * k_stride + t * t_stride] in_k, summed in k's order; then ReLU (gate == out)
 * or masked where gate_t <= 0 (gate: the rows below, whose ReLU the sums pass back through), or as it is (no gate).
 * Inlined with tile and n_blocks constant, so that the tile * n_blocks sums stay in registers. */
static inline __attribute__((always_inline)) void dense_tile(const float *coef, int64_t k_stride, int64_t t_stride,
                                                             const float *bias, const float *in, int64_t n_in,
                                                             const float *gate, float *out, int64_t width, int tile,
                                                             int n_blocks) {
    lanes sum[MOST_SUMS];
    for (int t = 0; t < tile; t++)
        for (int b = 0; b < n_blocks; b++) sum[t * n_blocks + b] = bias ? broadcast(bias[t]) : zero();
    for (int64_t k = 0; k < n_in; k++) {
        lanes x[MOST_SUMS];
        for (int b = 0; b < n_blocks; b++) x[b] = load(in + k * width + b * LANES);
        for (int t = 0; t < tile; t++) {
            float c = coef[k * k_stride + t * t_stride];
            for (int b = 0; b < n_blocks; b++) sum[t * n_blocks + b] = add_scaled(sum[t * n_blocks + b], c, x[b]);
        }
    }
    for (int t = 0; t < tile; t++)
        for (int b = 0; b < n_blocks; b++) {
            lanes y = sum[t * n_blocks + b];
            int64_t at = t * width + b * LANES;
            store(out + at, !gate ? y : where_positive(gate == out ? y : load(gate + at), y));
        }
}

/* dense_tile for n_out rows (rows t_stride apart in coef, 1 in bias) over `blocks` blocks, so that there are always
 * several independent sums to add to: with AVX-512, 8 rows by 2 blocks at a time, and a layer's few outputs (such as
 * the Q-values) 2 or 1 rows by up to 8 blocks; with fewer registers, tiles of at most MOST_SUMS. */
static void dense(const float *coef, int64_t k_stride, int64_t t_stride, const float *bias, const float *in,
                  int64_t n_in, const float *gate, float *out, int64_t width, int64_t n_out, int64_t blocks) {
    for (int64_t t = 0; t < n_out;) {
        int tile = MOST_SUMS == LANES && n_out - t >= 8 ? 8 : n_out - t >= 2 ? 2 : 1;
        int most = MOST_SUMS == LANES ? (tile == 8 ? 2 : 8) : MOST_SUMS / tile; /* blocks */
        for (int64_t b = 0; b < blocks;) {
            int64_t at = t * width + b * LANES;
            int n_blocks = blocks - b >= most ? most : blocks - b >= 2 ? 2 : 1;
            const float *c = coef + t * t_stride, *bias_t = bias ? bias + t : NULL, *x = in + b * LANES;
            const float *g = gate == out ? out + at : gate ? gate + at : NULL;
#define DENSE_TILE(rows, n)                                                           \
    case rows * 16 + n:                                                               \
        dense_tile(c, k_stride, t_stride, bias_t, x, n_in, g, out + at, width, rows, n); \
        break;
            switch (tile * 16 + n_blocks) {
#if MOST_SUMS == 16
                DENSE_TILE(8, 2) DENSE_TILE(8, 1) DENSE_TILE(2, 8) DENSE_TILE(1, 8)
#elif MOST_SUMS == 4
                DENSE_TILE(1, 4)
#endif
#if MOST_SUMS >= 4
                DENSE_TILE(2, 2)
#endif
                DENSE_TILE(2, 1) DENSE_TILE(1, 2) DENSE_TILE(1, 1)
            }
#undef DENSE_TILE
            b += n_blocks;
        }
        t += tile;
    }
}

/* Every layer's rows of act for the blocks of LANES samples from lo that cover lo:hi. */
static void forward(const Net *net, const float *params, float *act, int64_t width, int64_t lo, int64_t hi) {
    const float *w = params;
    int64_t row_in = 0, blocks = (hi - lo + LANES - 1) / LANES;
    for (int64_t layer = 0; layer < net->n_layers; layer++) {
        int64_t fan_in = net->sizes[layer], fan_out = net->sizes[layer + 1], row_out = row_in + fan_in;
        float *y = act + row_out * width + lo;
        dense(w, fan_out, 1, w + fan_in * fan_out, act + row_in * width + lo, fan_in,
              layer < net->n_layers - 1 ? y : NULL, y, width, fan_out, blocks);
        w += fan_in * fan_out + fan_out;
        row_in = row_out;
    }
}

/* g[ti * stride + tj] = lane_sum(sum over the blocks of x_ti * d_tj) for ti < rows, tj < cols (x and d: rows width
 * apart, from the chunk's first sample; d = NULL: ones, for the bias). rows * cols is at most MOST_SUMS. */
static inline __attribute__((always_inline)) void gradient_tile(const float *x, const float *d, int64_t blocks,
                                                                int64_t width, float *g, int64_t stride, int rows,
                                                                int cols) {
    lanes dot[MOST_SUMS];
    for (int m = 0; m < rows * cols; m++) dot[m] = zero();
    for (int64_t k = 0; k < blocks; k++)
        for (int ti = 0; ti < rows; ti++) {
            lanes xk = load(x + ti * width + k * LANES);
            for (int tj = 0; tj < cols; tj++) {
                int m = ti * cols + tj;
                dot[m] = d ? add_product(dot[m], xk, load(d + tj * width + k * LANES)) : add(dot[m], xk);
            }
        }
#if PARTS == 1
    if (rows * cols == LANES) {
        lanes sums = lane_sums(dot);
        for (int ti = 0; ti < rows; ti++)
            memcpy(g + ti * stride, (const float *)&sums + ti * cols, sizeof(float) * cols);
        return;
    }
#endif
    for (int ti = 0; ti < rows; ti++)
        for (int tj = 0; tj < cols; tj++) g[ti * stride + tj] = lane_sum(dot[ti * cols + tj]);
}

/* gw[i * fan_out + j] = the dot product of rows x_i and d_j over the chunk's blocks (d = NULL: gw[j], the sum of
 * x_j), in tiles of MOST_SUMS products where the sizes allow it, else one by one. */
static void gradient(const float *x, int64_t fan_in, const float *d, int64_t fan_out, int64_t blocks, int64_t width,
                     float *gw) {
    int cols = fan_out % 8 == 0 ? 8 : fan_out % 4 == 0 ? 4 : fan_out % 2 == 0 ? 2 : 1;
    cols = cols < MOST_SUMS ? cols : MOST_SUMS;
    int rows = MOST_SUMS / cols;
    if (fan_in % rows) rows = cols = 1;
    for (int64_t i = 0; i < fan_in; i += rows)
        for (int64_t j = 0; j < fan_out; j += cols) {
            const float *xi = x + i * width, *dj = d ? d + j * width : NULL;
            float *g = gw + i * fan_out + j;
#define GRADIENT_TILE(rows, cols)                                   \
    case rows * 32 + cols:                                          \
        gradient_tile(xi, dj, blocks, width, g, fan_out, rows, cols); \
        break;
            switch (rows * 32 + cols) { /* the tiles of MOST_SUMS products, and one by one */
#if MOST_SUMS == 16
                GRADIENT_TILE(2, 8) GRADIENT_TILE(4, 4) GRADIENT_TILE(8, 2) GRADIENT_TILE(16, 1)
#elif MOST_SUMS == 4
                GRADIENT_TILE(1, 4) GRADIENT_TILE(2, 2) GRADIENT_TILE(4, 1)
#else
                GRADIENT_TILE(1, 2) GRADIENT_TILE(2, 1)
#endif
                GRADIENT_TILE(1, 1)
            }
#undef GRADIENT_TILE
        }
}

/* The LANES x LANES floats of t, transposed: t[l][r] = t[r][l] before. Four stages: at stage B, rows r and r + B
 * (r & B == 0) swap the B x B blocks off their diagonal, so that after B = 8, 4, 2, 1 every block is transposed. A
 * stage of blocks as wide as a part or wider swaps whole parts; a narrower one shuffles each part's lanes (indices
 * from PART_LANES on are row r + B's). */
#if PART_LANES == 16
#define STAGE_8_FIRST 0, 1, 2, 3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21, 22, 23
#define STAGE_8_SECOND 8, 9, 10, 11, 12, 13, 14, 15, 24, 25, 26, 27, 28, 29, 30, 31
#define STAGE_4_FIRST 0, 1, 2, 3, 16, 17, 18, 19, 8, 9, 10, 11, 24, 25, 26, 27
#define STAGE_4_SECOND 4, 5, 6, 7, 20, 21, 22, 23, 12, 13, 14, 15, 28, 29, 30, 31
#define STAGE_2_FIRST 0, 1, 16, 17, 4, 5, 20, 21, 8, 9, 24, 25, 12, 13, 28, 29
#define STAGE_2_SECOND 2, 3, 18, 19, 6, 7, 22, 23, 10, 11, 26, 27, 14, 15, 30, 31
#define STAGE_1_FIRST 0, 16, 2, 18, 4, 20, 6, 22, 8, 24, 10, 26, 12, 28, 14, 30
#define STAGE_1_SECOND 1, 17, 3, 19, 5, 21, 7, 23, 9, 25, 11, 27, 13, 29, 15, 31
#elif PART_LANES == 8
#define STAGE_4_FIRST 0, 1, 2, 3, 8, 9, 10, 11
#define STAGE_4_SECOND 4, 5, 6, 7, 12, 13, 14, 15
#define STAGE_2_FIRST 0, 1, 8, 9, 4, 5, 12, 13
#define STAGE_2_SECOND 2, 3, 10, 11, 6, 7, 14, 15
#define STAGE_1_FIRST 0, 8, 2, 10, 4, 12, 6, 14
#define STAGE_1_SECOND 1, 9, 3, 11, 5, 13, 7, 15
#else
#define STAGE_2_FIRST 0, 1, 4, 5
#define STAGE_2_SECOND 2, 3, 6, 7
#define STAGE_1_FIRST 0, 4, 2, 6
#define STAGE_1_SECOND 1, 5, 3, 7
#endif
#define PART_STAGE(B)                                                              \
    for (int r = 0; r < LANES; r++)                                                \
        if (!(r & B))                                                              \
            for (int k = 0; k < PARTS; k++) {                                      \
                part a = t[r].p[k], b = t[r + B].p[k];                             \
                t[r].p[k] = __builtin_shufflevector(a, b, STAGE_##B##_FIRST);      \
                t[r + B].p[k] = __builtin_shufflevector(a, b, STAGE_##B##_SECOND); \
            }
#define WHOLE_PARTS_STAGE(B)                                         \
    for (int r = 0; r < LANES; r++)                                  \
        if (!(r & B))                                                \
            for (int k = 0; k < PARTS; k++)                          \
                if (!(k & (B / PART_LANES))) {                       \
                    part swap = t[r].p[k + B / PART_LANES];          \
                    t[r].p[k + B / PART_LANES] = t[r + B].p[k];      \
                    t[r + B].p[k] = swap;                            \
                }
static inline __attribute__((always_inline)) void transpose(lanes t[LANES]) {
#if PART_LANES == 16
    PART_STAGE(8) PART_STAGE(4) PART_STAGE(2) PART_STAGE(1)
#elif PART_LANES == 8
    WHOLE_PARTS_STAGE(8) PART_STAGE(4) PART_STAGE(2) PART_STAGE(1)
#else
    WHOLE_PARTS_STAGE(8) WHOLE_PARTS_STAGE(4) PART_STAGE(2) PART_STAGE(1)
#endif
}

/* gw[r * stride:][:LANES] = the sum of x_r[s] d[s] over the samples s in order, for r < rows (x: rows width apart;
 * d: sample-major), and with gb, gb[:LANES] = the sum of d[s]: several independent sums, so that each addition's
 * latency is hidden behind the others', SAMPLE_ROWS at most (and the bias's) to stay in registers. */
#define SAMPLE_ROWS (MOST_SUMS < 8 ? MOST_SUMS : 8)
static inline __attribute__((always_inline)) void sample_sums(const float *x, int64_t width, const lanes *d,
                                                              int64_t samples, float *gw, int64_t stride, int rows,
                                                              float *gb) {
    lanes acc[SAMPLE_ROWS], bias = zero();
    for (int r = 0; r < rows; r++) acc[r] = zero();
    for (int64_t s = 0; s < samples; s++) {
        lanes ds = d[s];
        for (int r = 0; r < rows; r++) acc[r] = add_scaled(acc[r], x[r * width + s], ds);
        if (gb) bias = add(bias, ds);
    }
    for (int r = 0; r < rows; r++) store(gw + r * stride, acc[r]);
    if (gb) store(gb, bias);
}

/* For a layer whose fan_out is a multiple of LANES: gw[i * fan_out + j] = the sum over the chunk's samples, in their
 * order, of x_i[s] d_j[s], and gb[j] = the sum of d_j[s]. Vectors run across LANES units j: the chunk's blocks of d
 * are transposed to sample-major rows in scratch (LANES vectors per block), so that each sum is one vector's lane and
 * no lanes are summed across. The padding after the chunk's last sample is left out: its zeros would add nothing. */
static void gradient_by_samples(const float *x, int64_t fan_in, const float *d, int64_t fan_out, int64_t samples,
                                int64_t width, float *gw, float *gb, lanes *scratch) {
    int64_t blocks = (samples + LANES - 1) / LANES;
    for (int64_t j = 0; j < fan_out; j += LANES) {
        for (int64_t k = 0; k < blocks; k++) {
            lanes *t = scratch + k * LANES;
            for (int r = 0; r < LANES; r++) t[r] = load(d + (j + r) * width + k * LANES);
            transpose(t);
        }
        for (int64_t i = 0; i < fan_in; i += SAMPLE_ROWS) { /* SAMPLE_ROWS at a time, then the rest; the bias with
                                                               the first */
            const float *xi = x + i * width;
            float *g = gw + i * fan_out + j, *b = i == 0 ? gb + j : NULL;
#define SAMPLE_SUMS(rows)                                                \
    case rows:                                                           \
        sample_sums(xi, width, scratch, samples, g, fan_out, rows, b); \
        break;
            switch (fan_in - i < SAMPLE_ROWS ? fan_in - i : SAMPLE_ROWS) {
#if SAMPLE_ROWS == 8
                SAMPLE_SUMS(8) SAMPLE_SUMS(7) SAMPLE_SUMS(6) SAMPLE_SUMS(5)
#endif
#if SAMPLE_ROWS >= 4
                SAMPLE_SUMS(4) SAMPLE_SUMS(3)
#endif
                SAMPLE_SUMS(2) SAMPLE_SUMS(1)
            }
#undef SAMPLE_SUMS
        }
    }
}

/* Backpropagate dL/dQ (the output rows of delta, samples lo:hi, zero elsewhere in their blocks)
 * into grad, laid out as params. act holds the forward pass; the hidden rows of delta are overwritten.
 * scratch: LANES floats per sample of width. */
static void backward(const Net *net, const float *params, const float *act, float *delta, float *grad, int64_t width,
                     int64_t lo, int64_t hi, lanes *scratch) {
    int64_t blocks = (hi - lo + LANES - 1) / LANES, w_at = net->n_params, row_out = net->n_units;
    for (int64_t layer = net->n_layers - 1; layer >= 0; layer--) {
        int64_t fan_in = net->sizes[layer], fan_out = net->sizes[layer + 1];
        int64_t row_in = row_out - fan_out - fan_in;
        row_out -= fan_out;
        w_at -= fan_in * fan_out + fan_out;
        float *gw = grad + w_at, *d = delta + row_out * width;
        if (fan_out % LANES == 0) {
            gradient_by_samples(act + row_in * width + lo, fan_in, d + lo, fan_out, hi - lo, width, gw,
                                gw + fan_in * fan_out, scratch);
        } else {
            gradient(act + row_in * width + lo, fan_in, d + lo, fan_out, blocks, width, gw);
            gradient(d + lo, fan_out, NULL, 1, blocks, width, gw + fan_in * fan_out);
        }
        if (layer == 0) break;
        dense(params + w_at, 1, fan_out, NULL, d + lo, fan_out, act + row_in * width + lo, delta + row_in * width + lo,
              width, fan_in, blocks); /* through the weights, then the ReLU below */
    }
}

/* Adam steps whose bias corrections each population keeps once computed (in its scratch: 1 MB). */
enum { KEPT_STEPS = 1 << 16 };

/* Adam's constants, with log2 of the betas for bias_correction, and the population's kept corrections: of step t,
 * 1 - beta1^t at kept[2 t] and sqrt(1 - beta2^t) at kept[2 t + 1] (zero until computed). */
typedef struct {
    double beta1, beta2, eps, log2_beta1, log2_beta2;
    double *kept;
} Adam;

/* 1 - beta^t. Once beta^t < 2^-56 this is 1.0 exactly (1 - x rounds to 1 for x < 2^-54, and pow errs by an ulp),
 * so pow is not called: with Keras' betas, from step 369 (beta1) and 38,798 (beta2) on. */
static inline double bias_correction(double beta, double log2_beta, int64_t t) {
    return (double)t * log2_beta < -56.0 ? 1.0 : 1.0 - pow(beta, (double)t);
}

/* The learning rate of step t: lr sqrt(1 - beta2^t) / (1 - beta1^t), its corrections computed once per population
 * (the agents' steps count through the same t). */
static inline float adam_rate(const Adam *adam, double lr, int64_t t) {
    double kept[2], *at = t < KEPT_STEPS ? adam->kept + 2 * t : kept;
    if (at == kept || at[0] == 0.0) {
        at[0] = bias_correction(adam->beta1, adam->log2_beta1, t);
        at[1] = sqrt(bias_correction(adam->beta2, adam->log2_beta2, t));
    }
    return (float)(lr * at[1] / at[0]);
}

/* One step of Keras' Adam (t counts from 1): eps is added to sqrt(v), the bias correction goes into the rate. */
static void adam_step(float *restrict params, float *restrict m, float *restrict v, const float *restrict grad,
                      int64_t n, int64_t t, double lr, const Adam *adam) {
    const float rate = adam_rate(adam, lr, t);
    const float b1 = (float)adam->beta1, b2 = (float)adam->beta2, e = (float)adam->eps;
    for (int64_t k = 0; k < n; k++) {
        float g = grad[k];
        m[k] = b1 * m[k] + (1.0f - b1) * g;
        v[k] = b2 * v[k] + (1.0f - b2) * g * g;
        params[k] -= rate * m[k] / (sqrtf(v[k]) + e);
    }
}

/* ---- the population: row i of every array is agent i (mirrored by Population in kernels.py) ---- */

typedef struct {
    int64_t n_layers, n_params, n_units, obs_size, n_actions, capacity_max, transition, episodes;
    const int64_t *sizes;
    const uint64_t *seeds;
    float *params, *target, *adam_m, *adam_v; /* [n, n_params] */
    int64_t *adam_t;
    const double *lr;
    const float *gamma;
    const int64_t *capacity, *batch_size, *fit_batch_size;
    const uint8_t *truncation_as_terminal, *double_q, *huber; /* DQN or Double DQN target; MSE or Huber loss */
    const uint8_t *chunk_targets; /* targets predicted again before each fit chunk (else once per minibatch) */
    const double *schedule; /* [n, episodes]: temperature or epsilon */
    float *memory; /* [n, capacity_max, transition]: s, s', a, r, terminal, Q_target(s', .), padding */
    int64_t *write, *stored;
    const uint8_t *learning;
    const int64_t *episode;
    double *ep_return, *ep_length, *ep_max_q, *ep_loss, *ep_grad_steps;
    /* this step */
    const int64_t *running;
    int64_t n_running, step;
    const float *obs, *next_obs, *reward; /* [n, obs_size], [n, obs_size], [n] */
    const uint8_t *terminated, *truncated, *reset_step;
    int64_t *actions;
    float *max_q;
    int64_t boltzmann, with_replacement;
    double beta1, beta2, adam_eps;
    int64_t batch_max; /* the largest minibatch of the population */
    float *scratch;    /* scratch_floats(pop) floats from a cache line: the kernels' working memory */
} Population;

/* The layout of Population for its Python mirror (src/engine/kernels.py) to check when it loads the library: the
 * struct's size, then each field's offset in declaration order; returns how many numbers it wrote. */
#define POPULATION_FIELDS(X) \
    X(n_layers) X(n_params) X(n_units) X(obs_size) X(n_actions) X(capacity_max) X(transition) X(episodes) \
    X(sizes) X(seeds) X(params) X(target) X(adam_m) X(adam_v) X(adam_t) X(lr) X(gamma) X(capacity) \
    X(batch_size) X(fit_batch_size) X(truncation_as_terminal) X(double_q) X(huber) X(chunk_targets) X(schedule) X(memory) X(write) X(stored) \
    X(learning) X(episode) X(ep_return) X(ep_length) X(ep_max_q) X(ep_loss) X(ep_grad_steps) X(running) \
    X(n_running) X(step) X(obs) X(next_obs) X(reward) X(terminated) X(truncated) X(reset_step) X(actions) \
    X(max_q) X(boltzmann) X(with_replacement) X(beta1) X(beta2) X(adam_eps) X(batch_max) X(scratch)
#define POPULATION_OFFSET(field) out[k++] = (int64_t)offsetof(Population, field);
int64_t population_layout(int64_t *out) {
    int64_t k = 0;
    out[k++] = (int64_t)sizeof(Population);
    POPULATION_FIELDS(POPULATION_OFFSET)
    return k;
}

/* The kernels' working memory, allocated once with the population (not per step, which cost page faults): Adam's
 * kept corrections first, then each kernel's own parts from `work`, in floats, each rounded up to whole vectors (those
 * of remember_and_learn below; act's and refresh_target_q's fit in). Besides the kept corrections, a kernel writes
 * each value it reads first, so nothing depends on what an earlier call left. */
typedef struct {
    int64_t kept, work, width, act, delta, one, grad, y, columns, indices, sample_major, total;
} Scratch;
static inline int64_t vectors(int64_t floats) { return (floats + LANES - 1) / LANES * LANES; }
static Scratch scratch_of(const Population *pop) {
    Scratch s;
    int64_t units = pop->n_units, width = s.width = pop->batch_max + LANES, at = 0;
#define PART(name, floats) s.name = at, at += vectors(floats);
    PART(kept, 2 * 2 * KEPT_STEPS) /* doubles: see Adam */
    s.work = at;
    PART(act, units * width) PART(delta, units * width) PART(one, units + pop->n_actions) PART(grad, pop->n_params)
    PART(y, width) PART(columns, (pop->transition + 1) * width)
    PART(indices, 2 * (4 * width + pop->capacity_max)) /* int64: slots, taken, ahead, permutation; uint32 draws */
    PART(sample_major, LANES * width)
#undef PART
    int64_t refresh = units * (pop->capacity_max + LANES), act = vectors(units + pop->n_actions) + 2 * pop->n_actions;
    s.total = s.work + (at - s.work > refresh ? at - s.work : refresh);
    if (s.work + act > s.total) s.total = s.work + act;
    return s;
}

int64_t scratch_floats(const Population *pop) { return scratch_of(pop).total; }

enum { STREAM_EXPLORE = 2, STREAM_SAMPLE = 3 };

/* An agent's minibatch at a step: uniform slots of its full memory, with or without replacement
 * (partial Fisher-Yates; permutation: capacity entries of scratch; draws: batch entries of scratch). */
void sample_slots(uint64_t seed, int64_t step, int64_t capacity, int64_t batch, int64_t with_replacement,
                  int64_t *permutation, uint32_t *draws, int64_t *slots) {
    stream_bits(stream_of(seed, STREAM_SAMPLE, (uint64_t)step), batch, draws);
    if (with_replacement) {
        for (int64_t s = 0; s < batch; s++) slots[s] = scaled(draws[s], capacity);
        return;
    }
    for (int64_t s = 0; s < capacity; s++) permutation[s] = s;
    for (int64_t s = 0; s < batch; s++) {
        int64_t j = s + scaled(draws[s], capacity - s), swap = permutation[s];
        permutation[s] = permutation[j];
        permutation[j] = swap;
        slots[s] = permutation[s];
    }
}

static Net net_of(const Population *pop) {
    Net net = {pop->n_layers, pop->sizes, pop->n_params, pop->n_units};
    return net;
}

typedef float pair __attribute__((vector_size(8)));
typedef int32_t pair_mask __attribute__((vector_size(8)));

/* Q(x, .) of one input, into q[n_actions]; buffer: n_units floats. Each unit's sum is added to in the inputs' order;
 * LANES units at a time it stays in a register until its layer is done. */
static void q_of(const Net *net, const float *params, const float *x, float *buffer, float *q) {
    const float *w = params;
    memcpy(buffer, x, sizeof(float) * net->sizes[0]);
    float *in = buffer;
    for (int64_t layer = 0; layer < net->n_layers; layer++) {
        int64_t fan_in = net->sizes[layer], fan_out = net->sizes[layer + 1], j = 0;
        const float *b = w + fan_in * fan_out;
        int relu = layer < net->n_layers - 1;
        float *restrict y = relu ? in + fan_in : q;
        for (; j + LANES <= fan_out; j += LANES) {
            lanes sum = load(b + j);
            for (int64_t i = 0; i < fan_in; i++) sum = add_scaled(sum, in[i], load(w + i * fan_out + j));
            store(y + j, relu ? relu_of(sum) : sum);
        }
        for (; j + 2 <= fan_out; j += 2) { /* then two at a time, in a register too (the Q-values) */
            pair sum, row;
            memcpy(&sum, b + j, sizeof sum);
            for (int64_t i = 0; i < fan_in; i++) {
                memcpy(&row, w + i * fan_out + j, sizeof row);
                sum += in[i] * row;
            }
            if (relu) sum = (pair)((pair_mask)sum & ~(sum < 0.0f));
            memcpy(y + j, &sum, sizeof sum);
        }
        int64_t rest = j; /* an odd unit left: added to in memory, input by input */
        for (; j < fan_out; j++) y[j] = b[j];
        for (int64_t i = 0; i < fan_in; i++)
            for (j = rest; j < fan_out; j++) y[j] += in[i] * w[i * fan_out + j];
        if (relu)
            for (j = rest; j < fan_out; j++) y[j] = y[j] < 0.0f ? 0.0f : y[j];
        w = b + fan_out;
        in = y;
    }
}

/* 1. Each running agent picks its action: Boltzmann (softmax of Q / temperature) or epsilon-greedy. */
void act(const Population *pop) {
    Net net = net_of(pop);
    int64_t n_actions = pop->n_actions;
    float *buffer = pop->scratch + scratch_of(pop).work; /* then exp((q_a - max q) / T) for each a, computed once */
    double *weight = (double *)(buffer + vectors(net.n_units + n_actions));
    fp_state fp = flush_denormals();
    float *q = buffer + net.n_units;
    for (int64_t r = 0; r < pop->n_running; r++) {
        int64_t i = pop->running[r];
        q_of(&net, pop->params + i * pop->n_params, pop->obs + i * pop->obs_size, buffer, q);
        int64_t best = 0;
        for (int64_t a = 1; a < n_actions; a++)
            if (q[a] > q[best]) best = a;
        pop->max_q[i] = q[best];
        int64_t e = pop->episode[i] < pop->episodes ? pop->episode[i] : pop->episodes - 1;
        double explore = pop->schedule[i * pop->episodes + e];
        uint32_t draws[4]; /* 0: the Boltzmann threshold or the explore/exploit coin, 1: the random action */
        philox_block(stream_of(pop->seeds[i], STREAM_EXPLORE, (uint64_t)pop->step), 0, draws);
        if (pop->boltzmann) { /* inverse CDF of softmax(q / T) */
            double total = 0.0, cumulative = 0.0;
            for (int64_t a = 0; a < n_actions; a++) total += weight[a] = exp(((double)q[a] - q[best]) / explore);
            double threshold = draws[0] * 0x1p-32 * total;
            int64_t choice = 0;
            for (int64_t a = 0; a < n_actions - 1; a++) {
                cumulative += weight[a];
                choice += threshold > cumulative;
            }
            pop->actions[i] = choice;
        } else {
            pop->actions[i] = draws[0] * 0x1p-32 < explore ? scaled(draws[1], n_actions) : best;
        }
    }
    restore_fp(fp);
}

/* Q_target(s', .) of every stored transition of the given agents, after their target networks changed. */
void refresh_target_q(const Population *pop, const int64_t *agents, int64_t n_agents) {
    Net net = net_of(pop);
    int64_t width = pop->capacity_max + LANES, next_col = pop->obs_size, q_col = 2 * pop->obs_size + 3;
    int64_t out = net.n_units - pop->n_actions;
    float *act = pop->scratch + scratch_of(pop).work;
    fp_state fp = flush_denormals();
    for (int64_t k = 0; k < n_agents; k++) {
        int64_t i = agents[k], count = pop->stored[i] < pop->capacity[i] ? pop->stored[i] : pop->capacity[i];
        float *memory = pop->memory + i * pop->capacity_max * pop->transition;
        for (int64_t f = 0; f < pop->obs_size; f++) memset(act + f * width + count, 0, sizeof(float) * LANES);
        for (int64_t s = 0; s < count; s++)
            for (int64_t f = 0; f < pop->obs_size; f++) act[f * width + s] = memory[s * pop->transition + next_col + f];
        forward(&net, pop->target + i * pop->n_params, act, width, 0, count);
        for (int64_t s = 0; s < count; s++)
            for (int64_t a = 0; a < pop->n_actions; a++)
                memory[s * pop->transition + q_col + a] = act[(out + a) * width + s];
    }
    restore_fp(fp);
}

/* Targets y[lo:hi] of agent i's minibatch (eq. 3): the online network picks a', the target network (cached
 * Q_target(s', .)) evaluates it; DQN's target lets the target network pick a' as well (max_a Q_target(s', a)).
 * columns: the minibatch column by column (column c of sample s at c * width + s), and a row of scratch after the
 * transition's. The online forward pass runs on s' in act's columns lo:hi, which then hold s again. */
static void targets(const Population *pop, const Net *net, int64_t i, float *columns, float *act, float *y,
                    int64_t width, int64_t lo, int64_t hi) {
    int64_t n_obs = pop->obs_size, out = net->n_units - pop->n_actions, n = hi - lo;
    const float *reward = columns + (2 * n_obs + 1) * width, *terminal = reward + width, *q_next = terminal + width;
    float *best = columns + pop->transition * width; /* the value a' was picked by, per sample */
    if (pop->double_q[i]) {
        for (int64_t f = 0; f < n_obs; f++)
            memcpy(act + f * width + lo, columns + (n_obs + f) * width + lo, sizeof(float) * n);
        forward(net, pop->params + i * pop->n_params, act, width, lo, hi);
    }
    const float *pick = pop->double_q[i] ? act + out * width : q_next; /* the values a' is picked by, per action */
    for (int64_t s = lo; s < hi; s++) {
        best[s] = pick[s];
        y[s] = q_next[s];
    }
    for (int64_t a = 1; a < pop->n_actions; a++) /* the first of the largest */
        for (int64_t s = lo; s < hi; s++) {
            int larger = pick[a * width + s] > best[s];
            best[s] = larger ? pick[a * width + s] : best[s];
            y[s] = larger ? q_next[a * width + s] : y[s];
        }
    for (int64_t s = lo; s < hi; s++) y[s] = reward[s] + pop->gamma[i] * (1.0f - terminal[s]) * y[s];
    if (pop->double_q[i]) /* s again, for the fit */
        for (int64_t f = 0; f < n_obs; f++) memcpy(act + f * width + lo, columns + f * width + lo, sizeof(float) * n);
}

/* The first of running[from:] that learns this step (n_running if none). */
static int64_t next_learner(const Population *pop, int64_t from) {
    while (from < pop->n_running && (pop->reset_step[pop->running[from]] || !pop->learning[pop->running[from]])) from++;
    return from;
}

/* Agent i's minibatch at this step. */
static void draw_slots(const Population *pop, int64_t i, int64_t *permutation, uint32_t *draws, int64_t *slots) {
    sample_slots(pop->seeds[i], pop->step, pop->capacity[i], pop->batch_size[i], pop->with_replacement, permutation,
                 draws, slots);
}

/* Prefetch the rows slots[from:to] of agent i's memory: each learner's minibatch is drawn one learner ahead, and
 * its rows are prefetched while the learner before it computes. */
static void prefetch_rows(const Population *pop, int64_t i, const int64_t *slots, int64_t from, int64_t to) {
    const float *memory = pop->memory + i * pop->capacity_max * pop->transition;
    for (int64_t s = from; s < to; s++) __builtin_prefetch(memory + slots[s] * pop->transition);
}

/* columns[c * width + s] = memory[slots[s] * T + c] for c < n_columns, s < batch (0 for s up to the next multiple of
 * LANES): the minibatch's scattered rows (T floats each, a multiple of LANES) read a vector at a time, LANES rows by
 * LANES columns transposed in registers. */
static void gather_columns(const float *memory, int64_t T, int64_t n_columns, const int64_t *slots, int64_t batch,
                           float *columns, int64_t width) {
    for (int64_t s = 0; s < batch; s += LANES)
        for (int64_t c = 0; c < n_columns; c += LANES) {
            lanes t[LANES];
            for (int r = 0; r < LANES; r++) t[r] = s + r < batch ? load(memory + slots[s + r] * T + c) : zero();
            transpose(t);
            for (int64_t k = 0; k < LANES && c + k < n_columns; k++) store(columns + (c + k) * width + s, t[k]);
        }
}

/* 2.-3. Store each running agent's transition; if it is learning, fit "one epoch" on its minibatch. */
void remember_and_learn(const Population *pop) {
    Net net = net_of(pop);
    int64_t n_obs = pop->obs_size, n_actions = pop->n_actions, T = pop->transition;
    int64_t obs_col = 0, next_col = n_obs, action_col = 2 * n_obs, reward_col = action_col + 1,
            terminal_col = action_col + 2, q_col = action_col + 3, out = net.n_units - n_actions;
    Scratch at = scratch_of(pop);
    int64_t width = at.width;
    float *act = pop->scratch + at.act, *delta = pop->scratch + at.delta, *one = pop->scratch + at.one;
    float *grad = pop->scratch + at.grad, *y = pop->scratch + at.y, *columns = pop->scratch + at.columns;
    int64_t *indices = (int64_t *)(pop->scratch + at.indices);
    lanes *sample_major = (lanes *)(pop->scratch + at.sample_major);
    int64_t *slots = indices, *taken = slots + width, *ahead = taken + width, *permutation = ahead + width;
    uint32_t *draws = (uint32_t *)(permutation + pop->capacity_max);
    Adam adam = {pop->beta1, pop->beta2, pop->adam_eps, log2(pop->beta1), log2(pop->beta2),
                 (double *)(pop->scratch + at.kept)};
    fp_state fp = flush_denormals();
    int64_t learner = next_learner(pop, 0);
    if (learner < pop->n_running) draw_slots(pop, pop->running[learner], permutation, draws, ahead);

    for (int64_t r = 0; r < pop->n_running; r++) {
        int64_t i = pop->running[r];
        if (pop->reset_step[i]) continue; /* the step after an episode's end returns the next first observation */
        float *memory = pop->memory + i * pop->capacity_max * T, *row = memory + pop->write[i] * T;
        const float *next_obs = pop->next_obs + i * n_obs;
        memcpy(row + obs_col, pop->obs + i * n_obs, sizeof(float) * n_obs);
        memcpy(row + next_col, next_obs, sizeof(float) * n_obs);
        row[action_col] = (float)pop->actions[i];
        row[reward_col] = pop->reward[i];
        row[terminal_col] = pop->terminated[i] || (pop->truncated[i] && pop->truncation_as_terminal[i]);
        q_of(&net, pop->target + i * pop->n_params, next_obs, one, row + q_col);
        pop->write[i] = (pop->write[i] + 1) % pop->capacity[i];
        pop->stored[i] += 1;
        if (!pop->learning[i]) continue;
        pop->ep_return[i] += pop->reward[i];
        pop->ep_length[i] += 1;
        pop->ep_max_q[i] += pop->max_q[i];

        int64_t batch = pop->batch_size[i], *swap = slots;
        slots = ahead; /* drawn when i was the next learner */
        ahead = swap;
        learner = next_learner(pop, r + 1);
        int64_t next = learner < pop->n_running ? pop->running[learner] : -1;
        int64_t next_batch = next < 0 ? 0 : pop->batch_size[next];
        if (next >= 0) draw_slots(pop, next, permutation, draws, ahead); /* see prefetch_rows */

        /* eq. 3, with the weights before this step (Keras predicts every target before it fits), or before
         * each chunk (chunk_targets: a Keras loop calling fit once per sample, predicting in between) */
        float *params = pop->params + i * pop->n_params;
        for (int64_t f = 0; f < n_obs; f++) memset(act + f * width + batch, 0, sizeof(float) * LANES); /* finite */
        int64_t chunk = pop->chunk_targets[i] ? pop->fit_batch_size[i] : batch;
        gather_columns(memory, T, q_col + n_actions, slots, batch, columns, width);
        for (int64_t s = 0; s < batch; s++) taken[s] = (int64_t)columns[action_col * width + s];
        for (int64_t f = 0; f < n_obs; f++)
            memcpy(act + f * width, columns + (obs_col + f) * width, sizeof(float) * batch);

        /* "one epoch": one Adam step per chunk of fit_batch_size samples, Keras' MSE (or Huber, delta 1) over all
         * outputs, where only the taken action has an error */
        for (int64_t lo = 0; lo < batch; lo += pop->fit_batch_size[i]) {
            int64_t hi = lo + pop->fit_batch_size[i] < batch ? lo + pop->fit_batch_size[i] : batch;
            int64_t end = lo + (hi - lo + LANES - 1) / LANES * LANES;
            if (lo % chunk == 0)
                targets(pop, &net, i, columns, act, y, width, lo, lo + chunk < batch ? lo + chunk : batch);
            forward(&net, params, act, width, lo, hi);
            float weight = 1.0f / (float)((hi - lo) * n_actions);
            double loss = 0.0;
            for (int64_t a = 0; a < n_actions; a++) memset(delta + (out + a) * width + lo, 0, sizeof(float) * (end - lo));
            for (int64_t s = lo; s < hi; s++) {
                float error = act[(out + taken[s]) * width + s] - y[s], size = fabsf(error);
                if (pop->huber[i] && size > 1.0f) {
                    loss += weight * (size - 0.5f);
                    delta[(out + taken[s]) * width + s] = error > 0.0f ? weight : -weight;
                } else if (pop->huber[i]) {
                    loss += weight * 0.5f * error * error;
                    delta[(out + taken[s]) * width + s] = weight * error;
                } else {
                    loss += weight * error * error;
                    delta[(out + taken[s]) * width + s] = 2.0f * weight * error;
                }
            }
            if (next >= 0) /* the next learner's rows, a share per chunk: a few misses in flight at a time */
                prefetch_rows(pop, next, ahead, lo * next_batch / batch, hi * next_batch / batch);
            backward(&net, params, act, delta, grad, width, lo, hi, sample_major);
            pop->adam_t[i] += 1;
            adam_step(params, pop->adam_m + i * pop->n_params, pop->adam_v + i * pop->n_params, grad, pop->n_params,
                      pop->adam_t[i], pop->lr[i], &adam);
            pop->ep_loss[i] += loss;
            pop->ep_grad_steps[i] += 1;
        }
    }
    restore_fp(fp);
}

/* The gradient of L = sum_s weight[s] (Q(x_s, a_s) - y_s)^2 for tests: x [obs][n], grad [n_params]; returns L
 * (-1 when out of memory). */
double mse_gradient(const int64_t *sizes, int64_t n_layers, const float *params, const float *x, const int64_t *taken,
                    const float *y, const float *weight, int64_t n, float *grad) {
    fp_state fp = flush_denormals();
    int64_t n_units = 0, n_params = 0;
    for (int64_t l = 0; l <= n_layers; l++) n_units += sizes[l];
    for (int64_t l = 0; l < n_layers; l++) n_params += sizes[l] * sizes[l + 1] + sizes[l + 1];
    Net net = {n_layers, sizes, n_params, n_units};
    int64_t width = n + LANES, out = n_units - sizes[n_layers];
    float *act = calloc((size_t)(2 * n_units * width), sizeof(float));
    lanes *sample_major = malloc(sizeof(lanes) * (size_t)width);
    if (!act || !sample_major) {
        free(act);
        free(sample_major);
        restore_fp(fp);
        return -1.0; /* out of memory: a loss is never negative */
    }
    float *delta = act + n_units * width;
    for (int64_t f = 0; f < sizes[0]; f++) memcpy(act + f * width, x + f * n, sizeof(float) * n);
    forward(&net, params, act, width, 0, n);
    double loss = 0.0;
    for (int64_t s = 0; s < n; s++) {
        float error = act[(out + taken[s]) * width + s] - y[s];
        loss += weight[s] * error * error;
        delta[(out + taken[s]) * width + s] = 2.0f * weight[s] * error;
    }
    backward(&net, params, act, delta, grad, width, 0, n, sample_major);
    free(sample_major);
    free(act);
    restore_fp(fp);
    return loss;
}
