/* Front-to-back Gaussian compositing on the CPU: forward and hand-written backward.
 *
 * Compiled at first use by gtr/splat/kernel.py (cc -O3 -fopenmp -shared) and loaded with ctypes.
 * Same maths as the pure-PyTorch reference (_CompositePairs in rasterize.py), which the tests hold it
 * equal to. Tiles are processed in parallel; each pixel walks its tile's depth-sorted Gaussians and
 * stops once the transmittance falls to T_MIN. The backward walks the same list from the back,
 * recovering T_i = T_{i+1} / (1 - alpha_i) as in 3DGS, with one gradient buffer per thread (static
 * schedule, so a given thread count always sums in the same order: gradients are deterministic).
 *
 * Gaussian arrays (M rows, float32, C-contiguous): mean2d [M,2] (u, v pixels), conic [M,3] (a, b, c),
 * opacity [M], radius [M] (pixels), features [M,F]. rows [P] (int64): Gaussian index of every
 * (tile, Gaussian) pair, sorted by tile then near to far; tile_start [n_tiles + 1] (int64) offsets.
 * Images are [height, width, F] (crop-relative); pixel (0,0) of the crop is at (x0, y0).
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif

#define ALPHA_MIN (1.0f / 255.0f)
#define ALPHA_MAX 0.99f
#define T_MIN 1e-4f
#define MAX_F 16

static inline int evaluate(const float *mean2d, const float *conic, const float *opacity, const float *radius,
                           int64_t g, float px, float py, float *alpha_out, float *dx_out, float *dy_out,
                           int *clamped) {
    float dx = px - mean2d[2 * g], dy = py - mean2d[2 * g + 1];
    float r = radius[g];
    if (fabsf(dx) > r || fabsf(dy) > r) return 0;
    float a = conic[3 * g], b = conic[3 * g + 1], c = conic[3 * g + 2];
    float power = -0.5f * (a * dx * dx + c * dy * dy) - b * dx * dy;
    if (power > 0.0f) return 0;
    float raw = opacity[g] * expf(power);
    if (raw < ALPHA_MIN) return 0;
    *clamped = raw >= ALPHA_MAX;
    *alpha_out = *clamped ? ALPHA_MAX : raw;
    *dx_out = dx;
    *dy_out = dy;
    return 1;
}

void composite_forward(const float *mean2d, const float *conic, const float *opacity, const float *radius,
                       const float *features, int F, const int64_t *rows, const int64_t *tile_start,
                       int tiles_x, int tiles_y, int tile, int x0, int y0, int width, int height,
                       float *image, float *final_t, int64_t *last, int threads) {
#ifdef _OPENMP
    omp_set_num_threads(threads);
#pragma omp parallel for schedule(dynamic, 4)
#endif
    for (int t = 0; t < tiles_x * tiles_y; ++t) {
        int tx = t % tiles_x, ty = t / tiles_x;
        for (int ly = 0; ly < tile; ++ly) {
            int y = ty * tile + ly;
            if (y >= height) break;
            for (int lx = 0; lx < tile; ++lx) {
                int x = tx * tile + lx;
                if (x >= width) break;
                float px = (float)(x + x0), py = (float)(y + y0);
                float T = 1.0f, acc[MAX_F] = {0};
                int64_t k = tile_start[t];
                for (; k < tile_start[t + 1]; ++k) {
                    if (T <= T_MIN) break;
                    int64_t g = rows[k];
                    float alpha, dx, dy;
                    int clamped;
                    if (!evaluate(mean2d, conic, opacity, radius, g, px, py, &alpha, &dx, &dy, &clamped)) continue;
                    float w = alpha * T;
                    const float *f = features + g * F;
                    for (int j = 0; j < F; ++j) acc[j] += w * f[j];
                    T *= 1.0f - alpha;
                }
                int64_t p = (int64_t)y * width + x;
                memcpy(image + p * F, acc, sizeof(float) * F);
                final_t[p] = T;
                last[p] = k;
            }
        }
    }
}

void composite_backward(const float *mean2d, const float *conic, const float *opacity, const float *radius,
                        const float *features, int F, const int64_t *rows, const int64_t *tile_start,
                        int tiles_x, int tiles_y, int tile, int x0, int y0, int width, int height,
                        const float *grad_image, const float *final_t, const int64_t *last, int64_t M,
                        float *grad_mean2d, float *grad_conic, float *grad_opacity, float *grad_features,
                        int threads) {
    int stride = 2 + 3 + 1 + F;
    float *buffers = (float *)calloc((size_t)threads * M * stride, sizeof(float));
#ifdef _OPENMP
    omp_set_num_threads(threads);
#pragma omp parallel for schedule(static)
#endif
    for (int t = 0; t < tiles_x * tiles_y; ++t) {
#ifdef _OPENMP
        float *buf = buffers + (size_t)omp_get_thread_num() * M * stride;
#else
        float *buf = buffers;
#endif
        int tx = t % tiles_x, ty = t / tiles_x;
        for (int ly = 0; ly < tile; ++ly) {
            int y = ty * tile + ly;
            if (y >= height) break;
            for (int lx = 0; lx < tile; ++lx) {
                int x = tx * tile + lx;
                if (x >= width) break;
                int64_t p = (int64_t)y * width + x;
                const float *gp = grad_image + p * F;
                float px = (float)(x + x0), py = (float)(y + y0);
                float T = final_t[p], behind = 0.0f;
                for (int64_t k = last[p] - 1; k >= tile_start[t]; --k) {
                    int64_t g = rows[k];
                    float alpha, dx, dy;
                    int clamped;
                    if (!evaluate(mean2d, conic, opacity, radius, g, px, py, &alpha, &dx, &dy, &clamped)) continue;
                    T /= 1.0f - alpha;
                    float w = alpha * T;
                    const float *f = features + g * F;
                    float *bg = buf + g * stride;
                    float g_dot_f = 0.0f;
                    for (int j = 0; j < F; ++j) {
                        g_dot_f += gp[j] * f[j];
                        bg[6 + j] += w * gp[j];
                    }
                    float grad_alpha = T * g_dot_f - behind / (1.0f - alpha);
                    behind += w * g_dot_f;
                    if (clamped) continue;
                    float gpow = grad_alpha * alpha;
                    float a = conic[3 * g], b = conic[3 * g + 1], c = conic[3 * g + 2];
                    bg[0] += gpow * (a * dx + b * dy);
                    bg[1] += gpow * (b * dx + c * dy);
                    bg[2] += -0.5f * gpow * dx * dx;
                    bg[3] += -gpow * dx * dy;
                    bg[4] += -0.5f * gpow * dy * dy;
                    bg[5] += gpow / (opacity[g] > 1e-12f ? opacity[g] : 1e-12f);
                }
            }
        }
    }
    for (int64_t g = 0; g < M; ++g) {
        float sum[6 + MAX_F] = {0};
        for (int th = 0; th < threads; ++th) {
            const float *bg = buffers + ((size_t)th * M + g) * stride;
            for (int j = 0; j < stride; ++j) sum[j] += bg[j];
        }
        grad_mean2d[2 * g] = sum[0];
        grad_mean2d[2 * g + 1] = sum[1];
        grad_conic[3 * g] = sum[2];
        grad_conic[3 * g + 1] = sum[3];
        grad_conic[3 * g + 2] = sum[4];
        grad_opacity[g] = sum[5];
        for (int j = 0; j < F; ++j) grad_features[g * F + j] = sum[6 + j];
    }
    free(buffers);
}

/* Bucket the (tile, Gaussian) pairs by tile, keeping the Gaussians' (depth) order within each tile.
 * Gaussian g covers tiles [tx0[g], tx1[g]] x [ty0[g], ty1[g]]. tile_start [n_tiles + 1] and rows
 * [sum of spans] are outputs. A counting sort: O(pairs + tiles). */
void build_pairs(const int64_t *tx0, const int64_t *tx1, const int64_t *ty0, const int64_t *ty1, int64_t M,
                 int tiles_x, int n_tiles, int64_t *tile_start, int64_t *rows) {
    memset(tile_start, 0, sizeof(int64_t) * (n_tiles + 1));
    for (int64_t g = 0; g < M; ++g)
        for (int64_t y = ty0[g]; y <= ty1[g]; ++y)
            for (int64_t x = tx0[g]; x <= tx1[g]; ++x) tile_start[y * tiles_x + x + 1]++;
    for (int t = 0; t < n_tiles; ++t) tile_start[t + 1] += tile_start[t];
    int64_t *fill = (int64_t *)malloc(sizeof(int64_t) * (n_tiles > 0 ? n_tiles : 1));
    memcpy(fill, tile_start, sizeof(int64_t) * n_tiles);
    for (int64_t g = 0; g < M; ++g)
        for (int64_t y = ty0[g]; y <= ty1[g]; ++y)
            for (int64_t x = tx0[g]; x <= tx1[g]; ++x) rows[fill[y * tiles_x + x]++] = g;
    free(fill);
}
