// The kernel-map sum of graspd's sparse convolution, out[o] += feats[i] @ weight[k] over the
// pairs (i, o) of each kernel offset k, with the gather, the product and the scatter fused:
// the input rows go from memory straight into registers, so the (pairs, Cin) and
// (pairs, Cout) buffers of the torch path (models/sparse_conv.py) are never written.
// Built on first use by models/native_conv.py (-O3 -march=native -fopenmp); the vectors are
// GCC/Clang vector extensions, so the same source builds for AVX2 and for NEON.
//
// Threads: each owns a contiguous range of output rows and takes, offset by offset, only the
// pairs that land in it, so no two threads write one row and no barrier is needed between
// offsets. Within a thread, pairs run in chunks of kChunk: a block of weight columns stays in
// L1 while the chunk's tiles of 6 pairs x 16 columns (12 vector accumulators) pass over it.
#include <omp.h>

#include <cstdint>
#include <cstring>
#include <type_traits>

namespace {

constexpr int kLanes = 8;
constexpr int64_t kChunk = 32;
typedef float Vec __attribute__((vector_size(kLanes * sizeof(float))));

inline Vec load(const float* p) {
  Vec v;
  std::memcpy(&v, p, sizeof v);
  return v;
}

inline void store(float* p, Vec v) { std::memcpy(p, &v, sizeof v); }

// R pairs x NB vectors of columns from col: out[outs[r]] += feats[ins[r]] @ w[:, col:col + 8 NB].
template <int R, int NB>
inline void tile(const float* feats, int64_t cin, const float* w, int64_t cout, const int64_t* ins,
                 const int64_t* outs, float* out, int64_t col) {
  Vec acc[R][NB];
  const float* x[R];
  for (int r = 0; r < R; ++r) {
    x[r] = feats + ins[r] * cin;
    for (int b = 0; b < NB; ++b) acc[r][b] = Vec{};
  }
  const float* wc = w + col;
  for (int64_t c = 0; c < cin; ++c, wc += cout) {
    Vec wv[NB];
    for (int b = 0; b < NB; ++b) wv[b] = load(wc + kLanes * b);
    for (int r = 0; r < R; ++r) {
      const float xs = x[r][c];
      for (int b = 0; b < NB; ++b) acc[r][b] += wv[b] * xs;
    }
  }
  for (int r = 0; r < R; ++r) {
    float* o = out + outs[r] * cout + col;
    for (int b = 0; b < NB; ++b) store(o + kLanes * b, load(o + kLanes * b) + acc[r][b]);
  }
}

// Rows of a tile: 6 pairs (or input channels) x 2 vectors = 12 accumulators and 2 weight
// vectors of the 16 registers; 6 x 16 ran the erf-cpu layers in 0.88x the time of 4 x 24.
constexpr int kTileRows = 6;

template <int N>
using Const = std::integral_constant<int, N>;

// f(Const<R>{}, first) over [0, n) in tiles of kTileRows rows, the last one shorter.
template <class F>
inline void in_row_tiles(int64_t n, F&& f) {
  int64_t t = 0;
  for (; t + kTileRows <= n; t += kTileRows) f(Const<kTileRows>{}, t);
  switch (n - t) {
    case 5: f(Const<5>{}, t); break;
    case 4: f(Const<4>{}, t); break;
    case 3: f(Const<3>{}, t); break;
    case 2: f(Const<2>{}, t); break;
    case 1: f(Const<1>{}, t); break;
    default: break;
  }
}

// f(Const<NB>{}, col) over the cout columns in blocks of 2 vectors, the last one 1 if cout is
// an odd number of vectors; cout is a multiple of kLanes (models/native_conv.py checks).
template <class F>
inline void in_column_blocks(int64_t cout, F&& f) {
  int64_t col = 0;
  for (; col + 2 * kLanes <= cout; col += 2 * kLanes) f(Const<2>{}, col);
  if (col < cout) f(Const<1>{}, col);
}

// Every column of m pairs.
inline void chunk(const float* feats, int64_t cin, const float* w, int64_t cout, const int64_t* ins,
                  const int64_t* outs, int64_t m, float* out) {
  in_column_blocks(cout, [&](auto nb, int64_t col) {
    in_row_tiles(m, [&](auto r, int64_t t) {
      tile<decltype(r)::value, decltype(nb)::value>(feats, cin, w, cout, ins + t, outs + t, out, col);
    });
  });
}

// The weight gradient of R rows of W (input channels c0..c0 + R) x NB vectors of columns from
// col, over m pairs: grad[c][col..] += sum_p feats[ins[p]][c] * grad_out[outs[p]][col..].
template <int R, int NB>
inline void weight_tile(const float* feats, int64_t cin, const float* grad_out, int64_t cout,
                        const int64_t* ins, const int64_t* outs, int64_t m, float* grad,
                        int64_t c0, int64_t col) {
  Vec acc[R][NB];
  for (int r = 0; r < R; ++r)
    for (int b = 0; b < NB; ++b) acc[r][b] = load(grad + (c0 + r) * cout + col + kLanes * b);
  for (int64_t p = 0; p < m; ++p) {
    const float* g = grad_out + outs[p] * cout + col;
    const float* x = feats + ins[p] * cin + c0;
    Vec gv[NB];
    for (int b = 0; b < NB; ++b) gv[b] = load(g + kLanes * b);
    for (int r = 0; r < R; ++r) {
      const float xs = x[r];
      for (int b = 0; b < NB; ++b) acc[r][b] += gv[b] * xs;
    }
  }
  for (int r = 0; r < R; ++r)
    for (int b = 0; b < NB; ++b) store(grad + (c0 + r) * cout + col + kLanes * b, acc[r][b]);
}

}  // namespace

// feats (num_in, cin), weight (num_offsets, cin, cout), out (num_out, cout): float32, C order.
// Pairs in_idx[p], out_idx[p] for p in [starts[s], starts[s + 1]) use weight[offsets[s]].
extern "C" void graspd_kernel_map_conv(const float* feats, int64_t cin, const float* weight, int64_t cout,
                                       const int64_t* in_idx, const int64_t* out_idx,
                                       const int64_t* offsets, const int64_t* starts, int64_t num_segments,
                                       float* out, int64_t num_out, int num_threads) {
#pragma omp parallel num_threads(num_threads)
  {
    const int64_t team = omp_get_num_threads(), me = omp_get_thread_num();
    const int64_t lo = num_out * me / team, hi = num_out * (me + 1) / team;
    int64_t ins[kChunk], outs[kChunk];
    for (int64_t s = 0; s < num_segments; ++s) {
      const float* w = weight + offsets[s] * cin * cout;
      int64_t m = 0;
      for (int64_t p = starts[s]; p < starts[s + 1]; ++p) {
        const int64_t o = out_idx[p];
        if (o < lo || o >= hi) continue;
        ins[m] = in_idx[p];
        outs[m] = o;
        if (++m == kChunk) {
          chunk(feats, cin, w, cout, ins, outs, m, out);
          m = 0;
        }
      }
      if (m) chunk(feats, cin, w, cout, ins, outs, m, out);
    }
  }
}

// Kernel-map queries against a dense table of a box of cells (models/sparse_conv.py
// _SiteTable): the site at cell base_cells[m] + deltas[k] is table[...] (-1 where none);
// graspd_table_cells has checked that every such cell lies inside the table.

// The cell of each of n sites (coords (n, 4) int64 [batch, x, y, z]) in a table of num_batches
// boxes of extent cells along x, y, z, one cell every step from lo: cells[m] =
// ((b * ex + ix) * ey + iy) * ez + iz with i = (c - lo) / step. Returns 1 when every site is on
// the box's grid and, with its reach (reach_lo to reach_hi steps along each axis), inside the
// box, else 0 (and cells are not to be used).
extern "C" int graspd_table_cells(const int64_t* coords, int64_t n, const int64_t* lo, const int64_t* extent,
                                  int64_t num_batches, int64_t step, const int64_t* reach_lo,
                                  const int64_t* reach_hi, int64_t* cells, int num_threads) {
  int inside = 1;
#pragma omp parallel for schedule(static) reduction(&& : inside) num_threads(num_threads)
  for (int64_t m = 0; m < n; ++m) {
    const int64_t* c = coords + 4 * m;
    bool ok = c[0] >= 0 && c[0] < num_batches;
    int64_t cell = c[0];
    for (int a = 0; a < 3; ++a) {
      const int64_t d = c[1 + a] - lo[a];
      const int64_t i = d / step;
      ok = ok && d >= 0 && d % step == 0 && i + reach_lo[a] >= 0 && i + reach_hi[a] < extent[a];
      cell = cell * extent[a] + i;
    }
    cells[m] = cell;
    inside = inside && ok;
  }
  return inside;
}

// Pairs (m, site) grouped by offset k, m ascending inside a group, written compacted to the
// front of rows and other (each holds num_offsets * num_base); counts[k] pairs per offset.
extern "C" void graspd_match_pairs(const int32_t* table, const int64_t* base_cells, int64_t num_base,
                                   const int64_t* deltas, int64_t num_offsets, int64_t* rows,
                                   int64_t* other, int64_t* counts, int num_threads) {
#pragma omp parallel for schedule(dynamic, 1) num_threads(num_threads)
  for (int64_t k = 0; k < num_offsets; ++k) {
    const int32_t* shifted = table + deltas[k];
    int64_t* r = rows + k * num_base;
    int64_t* o = other + k * num_base;
    int64_t n = 0;
    for (int64_t m = 0; m < num_base; ++m) {
      const int32_t site = shifted[base_cells[m]];
      if (site >= 0) {
        r[n] = m;
        o[n] = site;
        ++n;
      }
    }
    counts[k] = n;
  }
  int64_t at = 0;  // offset k's run moves to at <= k * num_base: memmove handles the overlap
  for (int64_t k = 0; k < num_offsets; ++k) {
    std::memmove(rows + at, rows + k * num_base, counts[k] * sizeof(int64_t));
    std::memmove(other + at, other + k * num_base, counts[k] * sizeof(int64_t));
    at += counts[k];
  }
}

// occupied (num_base, num_offsets), row-major: 1.0 where the cell of (m, k) holds a site, else
// 0.0 (float: the stem's occupancy matmul takes it as it is).
extern "C" void graspd_occupancy(const int32_t* table, const int64_t* base_cells, int64_t num_base,
                                 const int64_t* deltas, int64_t num_offsets, float* occupied,
                                 int num_threads) {
#pragma omp parallel for schedule(static) num_threads(num_threads)
  for (int64_t m = 0; m < num_base; ++m) {
    const int32_t* at = table + base_cells[m];
    float* row = occupied + m * num_offsets;
    for (int64_t k = 0; k < num_offsets; ++k) row[k] = at[deltas[k]] >= 0 ? 1.0f : 0.0f;
  }
}

// grad_weight (num_offsets, cin, cout) += for each run s, the sum over its pairs p of
// feats[in_idx[p]]^T grad_out[out_idx[p]], into grad_weight[offsets[s]]. Runs are spread
// over the threads (each W[k] has one writer); inside a run, chunks of kChunk pairs pass
// every 6 x 16 tile of W while their rows stay in L1.
extern "C" void graspd_kernel_map_weight_grad(const float* feats, int64_t cin, const float* grad_out,
                                              int64_t cout, const int64_t* in_idx, const int64_t* out_idx,
                                              const int64_t* offsets, const int64_t* starts,
                                              int64_t num_segments, float* grad_weight, int num_threads) {
#pragma omp parallel for schedule(dynamic, 1) num_threads(num_threads)
  for (int64_t s = 0; s < num_segments; ++s) {
    float* grad = grad_weight + offsets[s] * cin * cout;
    for (int64_t a = starts[s]; a < starts[s + 1]; a += kChunk) {
      const int64_t m = starts[s + 1] - a < kChunk ? starts[s + 1] - a : kChunk;
      const int64_t* ins = in_idx + a;
      const int64_t* outs = out_idx + a;
      in_column_blocks(cout, [&](auto nb, int64_t col) {
        in_row_tiles(cin, [&](auto r, int64_t c0) {
          weight_tile<decltype(r)::value, decltype(nb)::value>(feats, cin, grad_out, cout, ins, outs, m, grad,
                                                               c0, col);
        });
      });
    }
  }
}
