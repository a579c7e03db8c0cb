// The adapters' SCGP loop for homographies, fundamental and essential matrices, compiled.
//
// A line-by-line port of the numpy loop `_lean_scgp` (its docstring and
// docs/ARCHITECTURE.md describe every step and why it is there): the same
// rounds, spectral selection, local optimization, MSAC comparison, biweight
// polish and plane-and-parallax, on the same working-frame data (the
// essential matrix's solver, refit and final polish are in essential.hpp,
// the Levenberg-Marquardt polish E and F share in sampson_lm.hpp). The numpy
// loop costs 5-50 us per numpy call on arrays of a few hundred entries, which
// is what kept it at 8-12x cv2's USAC; here those steps are plain loops.
// Minimal solvers and fits are the numpy ones in exact arithmetic terms
// (closed-form 4-point homography, 7-point pencil, moment-matrix DLT and
// 8-point fits), with the smallest eigenvector of the 9x9 moment matrix
// by inverse iteration on its Cholesky factor (a cyclic Jacobi sweep when
// that fails) instead of LAPACK.

#ifndef SCGP_LEAN_CORE
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <numeric>
#include <vector>

namespace py = pybind11;

// The loop below is compiled twice from this one file (it includes itself):
// once for the baseline instruction set and, on x86-64 with GCC, once with
// AVX2 and FMA, picked at run time by the CPU. The moment sums and residual
// passes take 18 % fewer instructions with 4-wide FMA (callgrind, graf at
// 2 px); a wheel built here still runs on a CPU without AVX2.
#define SCGP_LEAN_CORE 1
namespace base_isa {
#include "lean.cpp"
}  // namespace base_isa
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define SCGP_LEAN_AVX2 1
#pragma GCC push_options
#pragma GCC target("avx2,fma")
namespace avx2_isa {
#include "lean.cpp"
}  // namespace avx2_isa
#pragma GCC pop_options
#endif

namespace {

bool use_avx2() {
#ifdef SCGP_LEAN_AVX2
    // SCGP_ROBUST_NATIVE_AVX2=0 keeps the baseline build (tests compare them).
    static const bool ok = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
                           !(std::getenv("SCGP_ROBUST_NATIVE_AVX2") &&
                             std::string(std::getenv("SCGP_ROBUST_NATIVE_AVX2")) == "0");
    return ok;
#else
    return false;
#endif
}

py::tuple run(const std::string& model, py::array_t<double, py::array::c_style | py::array::forcecast> data,
              py::array_t<int64_t, py::array::c_style | py::array::forcecast> spec_idx,
              py::array_t<int64_t, py::array::c_style | py::array::forcecast> order, uint64_t seed,
              py::object prior_fn, py::dict c) {
#ifdef SCGP_LEAN_AVX2
    if (use_avx2()) return avx2_isa::run(model, data, spec_idx, order, seed, prior_fn, c);
#endif
    return base_isa::run(model, data, spec_idx, order, seed, prior_fn, c);
}

py::object fit_pairs(const std::string& model, py::array_t<double, py::array::c_style | py::array::forcecast> src,
                     py::array_t<double, py::array::c_style | py::array::forcecast> dst, double threshold,
                     bool common_scale, int64_t min_inliers,
                     py::array_t<int64_t, py::array::c_style | py::array::forcecast> order, py::object rng,
                     py::object prior_fn, py::dict c) {
#ifdef SCGP_LEAN_AVX2
    if (use_avx2())
        return avx2_isa::fit_pairs(model, src, dst, threshold, common_scale, min_inliers, order, rng, prior_fn,
                                   c);
#endif
    return base_isa::fit_pairs(model, src, dst, threshold, common_scale, min_inliers, order, rng, prior_fn, c);
}

py::array_t<double> consistency(py::array_t<double, py::array::c_style | py::array::forcecast> data,
                                int k) {
#ifdef SCGP_LEAN_AVX2
    if (use_avx2()) return avx2_isa::consistency(data, k);
#endif
    return base_isa::consistency(data, k);
}

py::tuple five_point(py::array_t<double, py::array::c_style | py::array::forcecast> x1,
                     py::array_t<double, py::array::c_style | py::array::forcecast> x2) {
#ifdef SCGP_LEAN_AVX2
    if (use_avx2()) return avx2_isa::five_point(x1, x2);
#endif
    return base_isa::five_point(x1, x2);
}

// ------------------------------------------------------------------ P3P
// `scgp_robust.models.pnp.p3p` (Grunert's quartic, Ferrari's roots), one
// sample at a time: the numpy solver's ~100 array operations cost ~350 us
// per round of 32-48 samples whatever the batch, a fifth of a 500-point PnP
// call at 70 % outliers. Same formulas, tolerances and output order (the
// roots of the split quartics first, sample by sample, then those of the
// nearly biquadratic ones); those take the biquadratic's roots here instead
// of numpy's companion-matrix eigenvalues (both polished by the same Newton
// steps on the full quartic).
constexpr double kP3PFlatTol = 1e-4;  // models/pnp.py: _P3P_FLAT_TOL

struct P3PRoot {
    int64_t sample;
    double v;
};

inline void frame_of(const double* P0, const double* P1, const double* P2, double F[3][3]) {
    // Columns e1, e2, n of the triangle's orthonormal frame (`_frames`).
    double d1[3], d2[3], e1[3], n[3], e2[3];
    for (int i = 0; i < 3; ++i) {
        d1[i] = P1[i] - P0[i];
        d2[i] = P2[i] - P0[i];
    }
    const double l1 = std::sqrt(d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]);
    for (int i = 0; i < 3; ++i) e1[i] = d1[i] / l1;
    n[0] = d1[1] * d2[2] - d1[2] * d2[1];
    n[1] = d1[2] * d2[0] - d1[0] * d2[2];
    n[2] = d1[0] * d2[1] - d1[1] * d2[0];
    const double ln = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    for (int i = 0; i < 3; ++i) n[i] /= ln;
    e2[0] = n[1] * e1[2] - n[2] * e1[1];
    e2[1] = n[2] * e1[0] - n[0] * e1[2];
    e2[2] = n[0] * e1[1] - n[1] * e1[0];
    for (int i = 0; i < 3; ++i) {
        F[i][0] = e1[i];
        F[i][1] = e2[i];
        F[i][2] = n[i];
    }
}

inline double newton_quartic(double x, const double c[5]) {
    for (int it = 0; it < 2; ++it) {
        const double f = (((x + c[1]) * x + c[2]) * x + c[3]) * x + c[4];
        const double df = ((4.0 * x + 3.0 * c[1]) * x + 2.0 * c[2]) * x + c[3];
        x = x - (std::abs(df) > 1e-300 ? f / (df == 0 ? 1.0 : df) : 0.0);
    }
    return x;
}

py::tuple p3p(py::array_t<double, py::array::c_style | py::array::forcecast> world_in,
              py::array_t<double, py::array::c_style | py::array::forcecast> image_in) {
    if (world_in.ndim() != 3 || world_in.shape(1) != 3 || world_in.shape(2) != 3 ||
        image_in.ndim() != 3 || image_in.shape(1) != 3 || image_in.shape(2) != 2 ||
        image_in.shape(0) != world_in.shape(0))
        throw std::invalid_argument("p3p: world (M, 3, 3) and image (M, 3, 2) expected");
    const int64_t M = world_in.shape(0);
    const double* W = world_in.data();
    const double* X = image_in.data();
    std::vector<double> J(static_cast<size_t>(M) * 9), Pq(M);
    std::vector<double> cf(static_cast<size_t>(M) * 5);  // monic quartics
    std::vector<double> coef(static_cast<size_t>(M) * 6);  // p, b2, ca, cb, cg, ok
    std::vector<P3PRoot> split_roots, rest_roots;
    for (int64_t s = 0; s < M; ++s) {
        const double* P = W + 9 * s;
        double* j = J.data() + 9 * s;
        for (int k = 0; k < 3; ++k) {
            const double x = X[6 * s + 2 * k], y = X[6 * s + 2 * k + 1];
            const double inv = 1.0 / std::sqrt(1.0 + (x * x + y * y));
            j[3 * k] = x * inv;
            j[3 * k + 1] = y * inv;
            j[3 * k + 2] = inv;
        }
        auto d2 = [&](int a, int b) {
            double acc = 0;
            for (int i = 0; i < 3; ++i) acc += (P[3 * a + i] - P[3 * b + i]) * (P[3 * a + i] - P[3 * b + i]);
            return acc;
        };
        const double a2 = d2(1, 2), b2 = d2(0, 2), c2 = d2(0, 1);
        double u1[3], u2[3];
        for (int i = 0; i < 3; ++i) {
            u1[i] = P[3 + i] - P[i];
            u2[i] = P[6 + i] - P[i];
        }
        const double cx = u1[1] * u2[2] - u1[2] * u2[1], cy = u1[2] * u2[0] - u1[0] * u2[2],
                     cz = u1[0] * u2[1] - u1[1] * u2[0];
        const double area2 = std::sqrt(cx * cx + cy * cy + cz * cz);
        auto dot = [&](int a, int b) { return j[3 * a] * j[3 * b] + j[3 * a + 1] * j[3 * b + 1] + j[3 * a + 2] * j[3 * b + 2]; };
        const double ca = dot(1, 2), cb = dot(0, 2), cg = dot(0, 1);
        double* co = coef.data() + 6 * s;
        co[5] = 0.0;
        if (!(area2 > kP3PFlatTol * (a2 + b2 + c2)) || !(std::max(std::max(ca, cb), cg) < 1.0 - 1e-12)) continue;
        const double p = (a2 - c2) / b2, q = (a2 + c2) / b2, ab = a2 / b2, cbb = c2 / b2;
        const double ca2 = ca * ca, cb2 = cb * cb, cg2 = cg * cg;
        double A[5];
        A[0] = (p - 1.0) * (p - 1.0) - 4.0 * cbb * ca2;
        A[1] = 4.0 * (p * (1.0 - p) * cb - (1.0 - q) * ca * cg + 2.0 * cbb * ca2 * cb);
        A[2] = 2.0 * (p * p - 1.0 + 2.0 * p * p * cb2 + 2.0 * (1.0 - cbb) * ca2 - 4.0 * q * ca * cb * cg +
                      2.0 * (1.0 - ab) * cg2);
        A[3] = 4.0 * (-p * (1.0 + p) * cb + 2.0 * ab * cg2 * cb - (1.0 - q) * ca * cg);
        A[4] = (1.0 + p) * (1.0 + p) - 4.0 * ab * cg2;
        co[0] = p; co[1] = b2; co[2] = ca; co[3] = cb; co[4] = cg;
        double amax = 0;
        for (double a : A) amax = std::max(amax, std::abs(a));
        if (!(std::abs(A[0]) > 1e-12 * amax)) continue;
        co[5] = 1.0;
        double* c = cf.data() + 5 * s;
        c[0] = 1.0;
        for (int i = 1; i < 5; ++i) c[i] = A[i] / A[0];
        // Ferrari (`_quartic_real_roots`).
        const double a1 = c[1], b1 = c[2], c1 = c[3], dd = c[4];
        const double aa = a1 * a1;
        const double pp = b1 - 0.375 * aa;
        const double qq = c1 - 0.5 * a1 * b1 + 0.125 * aa * a1;
        const double rr = dd - 0.25 * a1 * c1 + 0.0625 * aa * b1 - (3.0 / 256.0) * aa * aa;
        const double k2 = pp, k1 = 0.25 * pp * pp - rr, k0 = -0.125 * qq * qq;
        const double PP = k1 - k2 * k2 / 3.0;
        const double QQ = 2.0 * k2 * k2 * k2 / 27.0 - k2 * k1 / 3.0 + k0;
        const double disc = 0.25 * QQ * QQ + PP * PP * PP / 27.0;
        double m;
        if (disc > 0) {
            const double sq = std::sqrt(disc);
            m = std::cbrt(-0.5 * QQ + sq) + std::cbrt(-0.5 * QQ - sq);
        } else {
            const double Pn = std::min(PP, -1e-300);
            double arg = (1.5 * QQ / Pn) * std::sqrt(-3.0 / Pn);
            arg = std::isnan(arg) ? arg : std::min(std::max(arg, -1.0), 1.0);
            m = 2.0 * std::sqrt(-Pn / 3.0) * std::cos(std::acos(arg) / 3.0);
        }
        m -= k2 / 3.0;
        for (int it = 0; it < 2; ++it) {
            const double f = ((m + k2) * m + k1) * m + k0;
            const double df = (3.0 * m + 2.0 * k2) * m + k1;
            m = m - (std::abs(df) > 1e-300 ? f / (df == 0 ? 1.0 : df) : 0.0);
        }
        const double scale = 1.0 + std::abs(pp) + std::sqrt(std::abs(rr));
        const bool split = m > 1e-10 * scale;
        if (split) {
            const double s2 = std::sqrt(2.0 * m);
            const double h = 0.5 * pp + m, g = qq / (2.0 * s2);
            const double tol = 1e-9 * scale * scale;
            for (double sign : {1.0, -1.0}) {
                const double dq = s2 * s2 - 4.0 * (h + sign * g);
                if (!(dq >= -tol)) continue;
                const double rt = std::sqrt(std::max(dq, 0.0));
                split_roots.push_back({s, newton_quartic(0.5 * (sign * s2 + rt) - 0.25 * a1, c)});
                split_roots.push_back({s, newton_quartic(0.5 * (sign * s2 - rt) - 0.25 * a1, c)});
            }
        } else {
            // Nearly biquadratic (q ~ 0): y⁴ + p y² + r, so y² = (-p ± sqrt(p² - 4r)) / 2.
            const double tol = 1e-9 * scale * scale;
            const double dz = pp * pp - 4.0 * rr;
            if (dz >= -tol) {
                const double rz = std::sqrt(std::max(dz, 0.0));
                for (double z : {0.5 * (-pp + rz), 0.5 * (-pp - rz)}) {
                    if (!(z >= -tol)) continue;
                    const double y = std::sqrt(std::max(z, 0.0));
                    rest_roots.push_back({s, newton_quartic(y - 0.25 * a1, c)});
                    rest_roots.push_back({s, newton_quartic(-y - 0.25 * a1, c)});
                }
            }
        }
    }
    split_roots.insert(split_roots.end(), rest_roots.begin(), rest_roots.end());
    std::vector<double> out;
    std::vector<int64_t> smp;
    out.reserve(split_roots.size() * 12);
    for (const P3PRoot& rt : split_roots) {
        const int64_t s = rt.sample;
        const double* co = coef.data() + 6 * s;
        const double p = co[0], b2 = co[1], ca = co[2], cb = co[3], cg = co[4];
        const double v = rt.v;
        const double den = 2.0 * (cg - v * ca);
        const double u = ((p - 1.0) * v * v - 2.0 * p * cb * v + 1.0 + p) / (den == 0 ? 1.0 : den);
        const double s1sq = b2 / (1.0 + v * v - 2.0 * v * cb);
        if (!(v > 0 && u > 0 && s1sq > 0 && den != 0 && std::isfinite(u) && std::isfinite(s1sq))) continue;
        const double s1 = std::sqrt(s1sq);
        const double depth[3] = {s1, u * s1, v * s1};
        const double* j = J.data() + 9 * s;
        const double* P = W + 9 * s;
        double cam[9];
        for (int k = 0; k < 3; ++k)
            for (int i = 0; i < 3; ++i) cam[3 * k + i] = j[3 * k + i] * depth[k];
        double Fw[3][3], Fc[3][3];
        frame_of(P, P + 3, P + 6, Fw);
        frame_of(cam, cam + 3, cam + 6, Fc);
        double R[9], t[3];
        for (int r = 0; r < 3; ++r)
            for (int cc = 0; cc < 3; ++cc)
                R[3 * r + cc] = Fc[r][0] * Fw[cc][0] + Fc[r][1] * Fw[cc][1] + Fc[r][2] * Fw[cc][2];
        bool fin = true;
        for (int r = 0; r < 3; ++r) {
            const double mc = (cam[r] + cam[3 + r] + cam[6 + r]) * (1.0 / 3.0);
            double rw = 0;
            for (int cc = 0; cc < 3; ++cc) rw += R[3 * r + cc] * ((P[cc] + P[3 + cc] + P[6 + cc]) * (1.0 / 3.0));
            t[r] = mc - rw;
        }
        for (double x : R) fin = fin && std::isfinite(x);
        for (double x : t) fin = fin && std::isfinite(x);
        if (!fin) continue;
        out.insert(out.end(), R, R + 9);
        out.insert(out.end(), t, t + 3);
        smp.push_back(s);
    }
    const py::ssize_t K = static_cast<py::ssize_t>(smp.size());
    py::array_t<double> params({K, static_cast<py::ssize_t>(12)});
    py::array_t<int64_t> sample(K);
    if (K) {
        std::memcpy(params.mutable_data(), out.data(), out.size() * sizeof(double));
        std::memcpy(sample.mutable_data(), smp.data(), smp.size() * sizeof(int64_t));
    }
    return py::make_tuple(params, sample);
}

double ambiguity(py::array_t<double, py::array::c_style | py::array::forcecast> G,
                 py::array_t<double, py::array::c_style | py::array::forcecast> x) {
    const int64_t M = static_cast<int64_t>(x.size());
    if (G.ndim() != 2 || G.shape(0) != M || G.shape(1) != M)
        throw std::invalid_argument("ambiguity: G must be (M, M) for x of shape (M,)");
    std::vector<double> xv(x.data(), x.data() + M);
    py::gil_scoped_release release;
#ifdef SCGP_LEAN_AVX2
    if (use_avx2()) return avx2_isa::krylov_ambiguity(G.data(), xv, M);
#endif
    return base_isa::krylov_ambiguity(G.data(), xv, M);
}

}  // namespace

PYBIND11_MODULE(_lean_native, mod) {
    mod.def("consistency", &consistency, py::arg("data"), py::arg("k"));
    mod.def("five_point", &five_point, py::arg("x1"), py::arg("x2"));
    mod.def("p3p", &p3p, py::arg("world"), py::arg("image"));
    mod.def("ambiguity", &ambiguity, py::arg("G"), py::arg("x"));
    mod.doc() = "Compiled SCGP loop of scgp_robust's OpenCV adapters (homography, fundamental, essential).";
    mod.attr("avx2") = use_avx2();
    mod.def("run", &run, py::arg("model"), py::arg("data"), py::arg("spec_idx"), py::arg("order"),
            py::arg("seed"), py::arg("prior_fn"), py::arg("config"));
    mod.def("fit_pairs", &fit_pairs, py::arg("model"), py::arg("src"), py::arg("dst"), py::arg("threshold"),
            py::arg("common_scale"), py::arg("min_inliers"), py::arg("order"), py::arg("rng"), py::arg("prior_fn"),
            py::arg("config"));
}

#else  // SCGP_LEAN_CORE: the loop itself, included once per instruction set.

namespace {

using Vec9 = std::array<double, 9>;
constexpr double kInf = std::numeric_limits<double>::infinity();

// ------------------------------------------------------------------ random
// xoshiro256** seeded by splitmix64: a fast, well-tested generator; the seed
// comes from the caller's numpy Generator, so results follow random_state.
struct Rng {
    uint64_t s[4];
    explicit Rng(uint64_t seed) {
        for (auto& x : s) {
            seed += 0x9E3779B97F4A7C15ULL;
            uint64_t z = seed;
            z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
            z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
            x = z ^ (z >> 31);
        }
    }
    static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
    uint64_t next() {
        const uint64_t result = rotl(s[1] * 5, 7) * 9;
        const uint64_t t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = rotl(s[3], 45);
        return result;
    }
    // Uniform integer in [0, n) (Lemire's multiply-shift; the bias is < n / 2^64).
    int64_t below(int64_t n) {
        return static_cast<int64_t>((static_cast<__uint128_t>(next()) * static_cast<uint64_t>(n)) >> 64);
    }
};

// m distinct indices uniform in [0, pool).
void distinct(Rng& rng, int64_t pool, int m, int64_t* out) {
    for (int k = 0; k < m; ++k) {
        for (;;) {
            int64_t x = rng.below(pool);
            bool dup = false;
            for (int j = 0; j < k; ++j) dup |= out[j] == x;
            if (!dup) {
                out[k] = x;
                break;
            }
        }
    }
}

// m distinct indices drawn from the cumulative distribution `cdf` (rejection of repeats).
void guided(Rng& rng, const std::vector<double>& cdf, int m, int64_t* out) {
    const double total = cdf.back();
    const int64_t n = static_cast<int64_t>(cdf.size());
    for (int k = 0; k < m; ++k) {
        auto taken = [&](int64_t x) {
            for (int j = 0; j < k; ++j)
                if (out[j] == x) return true;
            return false;
        };
        for (int tries = 0;; ++tries) {
            const double u = static_cast<double>(rng.next() >> 11) * (1.0 / 9007199254740992.0) * total;
            int64_t x = std::min<int64_t>(std::upper_bound(cdf.begin(), cdf.end(), u) - cdf.begin(), n - 1);
            // After 64 repeats (weights on fewer than m points) a uniform index.
            if (tries > 64 && taken(x)) x = rng.below(n);
            if (!taken(x)) {
                out[k] = x;
                break;
            }
        }
    }
}

// -------------------------------------------------------------- linear algebra
// Eigen-decomposition of a symmetric n x n matrix (row-major, destroyed) by
// cyclic Jacobi rotations; eigenvalues ascending, eigenvector k in column k.
template <int N>
void jacobi(double* A, double* ev, double* V) {
    for (int i = 0; i < N * N; ++i) V[i] = 0.0;
    for (int i = 0; i < N; ++i) V[i * N + i] = 1.0;
    for (int sweep = 0; sweep < 60; ++sweep) {
        double off = 0.0, diag = 0.0;
        for (int p = 0; p < N; ++p) {
            diag += A[p * N + p] * A[p * N + p];
            for (int q = p + 1; q < N; ++q) off += A[p * N + q] * A[p * N + q];
        }
        if (off <= 1e-34 * diag || off == 0.0) break;
        for (int p = 0; p < N; ++p) {
            for (int q = p + 1; q < N; ++q) {
                const double apq = A[p * N + q];
                if (apq == 0.0) continue;
                const double app = A[p * N + p], aqq = A[q * N + q];
                const double theta = (aqq - app) / (2.0 * apq);
                const double t = (theta >= 0 ? 1.0 : -1.0) /
                                 (std::fabs(theta) + std::sqrt(theta * theta + 1.0));
                const double c = 1.0 / std::sqrt(t * t + 1.0), s = t * c;
                for (int k = 0; k < N; ++k) {
                    const double akp = A[k * N + p], akq = A[k * N + q];
                    A[k * N + p] = c * akp - s * akq;
                    A[k * N + q] = s * akp + c * akq;
                }
                for (int k = 0; k < N; ++k) {
                    const double apk = A[p * N + k], aqk = A[q * N + k];
                    A[p * N + k] = c * apk - s * aqk;
                    A[q * N + k] = s * apk + c * aqk;
                }
                for (int k = 0; k < N; ++k) {
                    const double vkp = V[k * N + p], vkq = V[k * N + q];
                    V[k * N + p] = c * vkp - s * vkq;
                    V[k * N + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    std::array<int, N> order;
    std::iota(order.begin(), order.end(), 0);
    std::sort(order.begin(), order.end(), [&](int a, int b) { return A[a * N + a] < A[b * N + b]; });
    double Vs[N * N];
    for (int k = 0; k < N; ++k) {
        ev[k] = A[order[k] * N + order[k]];
        for (int i = 0; i < N; ++i) Vs[i * N + k] = V[i * N + order[k]];
    }
    for (int i = 0; i < N * N; ++i) V[i] = Vs[i];
}

// Smallest eigenvector of a symmetric positive semi-definite 9x9 moment
// matrix by inverse iteration on one Cholesky factorization of M + δI
// (δ = 1e-12 of the largest diagonal entry: the shift keeps exact data,
// whose moment matrix is singular to rounding, factorizable, and changes no
// eigenvector). The smallest eigenvalue of a moment matrix is the noise
// level, far below the next, so four steps from the all-ones vector reach
// rounding level. A second vector, kept orthogonal to the first, estimates
// the next eigenvalue: false when it is at rounding level too (the points do
// not determine the model), the test the Jacobi fallback makes exactly.
// Cholesky factorization in place of a symmetric 9x9 matrix (row-major):
// the lower triangle becomes L (the upper one is left as it was); false at
// a pivot that is not positive.
bool cholesky9(double* L) {
    for (int j = 0; j < 9; ++j) {
        double d = L[j * 9 + j];
        for (int k = 0; k < j; ++k) d -= L[j * 9 + k] * L[j * 9 + k];
        if (!(d > 0)) return false;
        d = std::sqrt(d);
        L[j * 9 + j] = d;
        for (int i = j + 1; i < 9; ++i) {
            double s = L[i * 9 + j];
            for (int k = 0; k < j; ++k) s -= L[i * 9 + k] * L[j * 9 + k];
            L[i * 9 + j] = s / d;
        }
    }
    return true;
}

bool smallest_eigvec9(const double* M, double* out) {
    double L[81];
    double dmax = 0;
    for (int i = 0; i < 9; ++i) dmax = std::max(dmax, M[i * 9 + i]);
    if (!(dmax > 0) || !std::isfinite(dmax)) return false;
    const double shift = 1e-12 * dmax;
    for (int i = 0; i < 81; ++i) L[i] = M[i];
    for (int i = 0; i < 9; ++i) L[i * 9 + i] += shift;
    bool ok = cholesky9(L);
    auto solve = [&L](double* x) {  // x <- (L L^T)^-1 x
        for (int i = 0; i < 9; ++i) {
            double s = x[i];
            for (int k = 0; k < i; ++k) s -= L[i * 9 + k] * x[k];
            x[i] = s / L[i * 9 + i];
        }
        for (int i = 8; i >= 0; --i) {
            double s = x[i];
            for (int k = i + 1; k < 9; ++k) s -= L[k * 9 + i] * x[k];
            x[i] = s / L[i * 9 + i];
        }
    };
    auto unit = [](double* x) {
        double n = 0;
        for (int i = 0; i < 9; ++i) n += x[i] * x[i];
        n = std::sqrt(n);
        if (!(n > 0) || !std::isfinite(n)) return false;
        for (int i = 0; i < 9; ++i) x[i] /= n;
        return true;
    };
    auto rayleigh = [M](const double* x) {
        double r = 0;
        for (int i = 0; i < 9; ++i) {
            double s = 0;
            for (int k = 0; k < 9; ++k) s += M[i * 9 + k] * x[k];
            r += x[i] * s;
        }
        return r;
    };
    if (ok) {
        double x[9], y[9];
        for (int i = 0; i < 9; ++i) {
            x[i] = 1.0;
            y[i] = (i & 1) ? -1.0 : 1.0 + 0.1 * i;
        }
        // Inverse iteration gains the gap ratio l1 / l2 per step: on a good
        // fit two steps already agree to rounding, so it stops there.
        for (int it = 0; it < 4 && ok; ++it) {
            double prev[9];
            for (int i = 0; i < 9; ++i) prev[i] = x[i];
            solve(x);
            ok = unit(x);
            double c = 0;
            for (int i = 0; i < 9; ++i) c += x[i] * prev[i];
            if (it > 0 && std::fabs(c) >= 1.0 - 1e-15) break;
        }
        // The second vector only has to show l2 > 0: against a (near) zero
        // l2 it converges at l2 / l3 per step, so two steps show it.
        for (int it = 0; it < 2 && ok; ++it) {
            double d = 0;
            for (int i = 0; i < 9; ++i) d += x[i] * y[i];
            for (int i = 0; i < 9; ++i) y[i] -= d * x[i];
            solve(y);
            d = 0;
            for (int i = 0; i < 9; ++i) d += x[i] * y[i];
            for (int i = 0; i < 9; ++i) y[i] -= d * x[i];
            ok = unit(y);
        }
        if (ok) {
            if (!(rayleigh(y) > 1e-12 * dmax)) return false;
            for (int i = 0; i < 9; ++i) out[i] = x[i];
            return true;
        }
    }
    double A[81], ev[9], V[81];
    for (int i = 0; i < 81; ++i) A[i] = M[i];
    jacobi<9>(A, ev, V);
    if (!(ev[1] > 1e-12 * ev[8])) return false;
    for (int a = 0; a < 9; ++a) out[a] = V[a * 9];
    return true;
}

double det3(const double* F) {
    return F[0] * (F[4] * F[8] - F[5] * F[7]) - F[1] * (F[3] * F[8] - F[5] * F[6]) +
           F[2] * (F[3] * F[7] - F[4] * F[6]);
}

// cv2's scaling of a flat H: H[2, 2] = 1, or unit norm when H[2, 2] is ~0.
bool scale_like_cv2(Vec9& h) {
    double nrm = 0.0;
    for (double x : h) nrm += x * x;
    nrm = std::sqrt(nrm);
    if (!(nrm > 0) || !std::isfinite(nrm)) return false;
    const double d = std::fabs(h[8]) > 1e-12 * nrm ? h[8] : nrm;
    for (double& x : h) x /= d;
    return true;
}

// ------------------------------------------------------------------ points
struct Pts {
    int64_t n = 0;
    std::vector<double> x, y, u, v;
    Pts() = default;
    Pts(const double* d, int64_t n_, const int64_t* idx) : n(n_), x(n_), y(n_), u(n_), v(n_) {
        for (int64_t i = 0; i < n; ++i) {
            const double* r = d + 4 * (idx ? idx[i] : i);
            x[i] = r[0];
            y[i] = r[1];
            u[i] = r[2];
            v[i] = r[3];
        }
    }
};

// A weighted 2-D scatter from its sums (weight, x, y, xx, xy, yy): on one
// line or at one spot?
bool flat_scatter(double sw, double sx, double sy, double sxx, double sxy, double syy) {
    if (!(sw > 0)) return true;
    const double a = sxx - sx * sx / sw, b = sxy - sx * sy / sw, c = syy - sy * sy / sw;
    const double half = 0.5 * (a + c);
    const double root = std::sqrt(std::max(0.25 * (a - c) * (a - c) + b * b, 0.0));
    const double big = half + root;
    return !(big > 0) || std::max(half - root, 0.0) < 1e-12 * big;
}

// ---------------------------------------------------------------- homography
struct HModel {
    static constexpr int m = 4;
    static constexpr int fit_size = 4;
    static constexpr int solutions = 1;       // most hypotheses of one minimal sample
    static constexpr int prefilter_points = 0;  // no preemptive scoring
    static constexpr bool radial = true;  // residuals are 2-D transfer errors

    // Closed form through projective bases, with `_h_minimal`'s tests.
    static int minimal(const Pts& P, const int64_t* id, Vec9* out, double tol) {
        static const int tri[4][3] = {{0, 1, 2}, {1, 2, 3}, {0, 2, 3}, {0, 1, 3}};
        double D[2][4];
        for (int img = 0; img < 2; ++img) {
            const std::vector<double>& X = img ? P.u : P.x;
            const std::vector<double>& Y = img ? P.v : P.y;
            double mx = 0, my = 0;
            for (int k = 0; k < 4; ++k) {
                mx += X[id[k]];
                my += Y[id[k]];
            }
            mx *= 0.25;
            my *= 0.25;
            double spread4 = 0;
            for (int k = 0; k < 4; ++k) {
                const double dx = X[id[k]] - mx, dy = Y[id[k]] - my;
                spread4 += dx * dx + dy * dy;
            }
            double mn = kInf;
            for (int t = 0; t < 4; ++t) {
                const int64_t i = id[tri[t][0]], j = id[tri[t][1]], k = id[tri[t][2]];
                D[img][t] = X[i] * (Y[j] - Y[k]) + X[j] * (Y[k] - Y[i]) + X[k] * (Y[i] - Y[j]);
                mn = std::min(mn, std::fabs(D[img][t]));
            }
            if (!(mn >= std::max(0.25 * tol * spread4, 1e-300))) return 0;
        }
        int flips = 0;
        for (int t = 0; t < 4; ++t) flips += D[0][t] * D[1][t] < 0;
        if (flips != 0 && flips != 4) return 0;
        static const int pj[3] = {1, 2, 0}, pk[3] = {2, 0, 1};
        double C[3][3];  // C[r][b]: adjugate row r, scaled by lambda'/lambda
        for (int r = 0; r < 3; ++r) {
            const double ratio = D[1][r + 1] / D[0][r + 1];
            const int64_t j = id[pj[r]], k = id[pk[r]];
            C[r][0] = (P.y[j] - P.y[k]) * ratio;
            C[r][1] = (P.x[k] - P.x[j]) * ratio;
            C[r][2] = (P.x[j] * P.y[k] - P.x[k] * P.y[j]) * ratio;
        }
        Vec9& H = out[0];
        double amax = 0;
        for (int a = 0; a < 3; ++a) {
            for (int b = 0; b < 3; ++b) {
                double s = 0;
                for (int r = 0; r < 3; ++r) {
                    const double q = a == 0 ? P.u[id[r]] : a == 1 ? P.v[id[r]] : 1.0;
                    s += q * C[r][b];
                }
                H[3 * a + b] = s;
                amax = std::max(amax, std::fabs(s));
            }
        }
        if (!(std::fabs(H[8]) > 1e-12 * amax)) return 0;
        const double h22 = H[8];
        for (double& e : H) e /= h22;
        for (double e : H)
            if (!std::isfinite(e)) return 0;
        return 1;
    }

    // Squared forward error of one point; inf behind the camera (w <= 0).
    static double sq_one(const double* h, const Pts& P, int64_t i) {
        const double w = h[6] * P.x[i] + h[7] * P.y[i] + h[8];
        if (!(w > 0)) return kInf;
        const double ex = (h[0] * P.x[i] + h[1] * P.y[i] + h[2]) / w - P.u[i];
        const double ey = (h[3] * P.x[i] + h[4] * P.y[i] + h[5]) / w - P.v[i];
        return ex * ex + ey * ey;
    }

    // sq_one of the points [j0, j1) into e[j0..j1): branch-free, so that it
    // vectorizes (the hypotheses' scoring pass; no majority flip, as in
    // `_h_score_sq`).
    static void sq_range(const double* h, const Pts& P, int64_t j0, int64_t j1, double* e) {
        const double* x = P.x.data();
        const double* y = P.y.data();
        const double* u = P.u.data();
        const double* v = P.v.data();
#pragma omp simd
        for (int64_t i = j0; i < j1; ++i) {
            const double w = h[6] * x[i] + h[7] * y[i] + h[8];
            const double inv = 1.0 / w;
            const double ex = (h[0] * x[i] + h[1] * y[i] + h[2]) * inv - u[i];
            const double ey = (h[3] * x[i] + h[4] * y[i] + h[5]) * inv - v[i];
            const double r = ex * ex + ey * ey;
            e[i] = w > 0 ? r : kInf;
        }
    }

    // Squared forward errors of every point; the majority side of the line at
    // infinity is the front (H is defined up to sign), as in `_h_sq`.
    static void sq_all(const double* h, const Pts& P, double* r2) {
        // Branch-free passes (r2 holds the depths in between), so that both
        // vectorize; points behind the camera are masked to infinity.
        const double* x = P.x.data();
        const double* y = P.y.data();
        const double* u = P.u.data();
        const double* v = P.v.data();
        const int64_t n = P.n;
        int64_t front = 0;
#pragma omp simd reduction(+ : front)
        for (int64_t i = 0; i < n; ++i) {
            const double w = h[6] * x[i] + h[7] * y[i] + h[8];
            r2[i] = w;
            front += w > 0;
        }
        const double sgn = 2 * front < n ? -1.0 : 1.0;
#pragma omp simd
        for (int64_t i = 0; i < n; ++i) {
            const double w = sgn * r2[i];
            const double inv = sgn / w;
            const double ex = (h[0] * x[i] + h[1] * y[i] + h[2]) * inv - u[i];
            const double ey = (h[3] * x[i] + h[4] * y[i] + h[5]) * inv - v[i];
            const double e = ex * ex + ey * ey;
            r2[i] = w > 0 ? e : kInf;
        }
    }

    // (Weighted) DLT from the 9x9 moment matrix; false when H is undetermined.
    static bool fit(const Pts& P, const std::vector<int64_t>& sel, const double* w, Vec9& out) {
        if (sel.size() < 4) return false;
        // The DLT moments have block structure: with P = [x, y, 1],
        // M = [[Z, 0, -Zu], [0, Z, -Zv], [-Zu, -Zv, Zr]] where Z = Σ w P Pᵀ,
        // Zu = Σ w u P Pᵀ, Zv = Σ w v P Pᵀ, Zr = Σ w (u² + v²) P Pᵀ: four
        // weights times the 6 entries of P Pᵀ per point, not 2 x 45. Z is
        // the source scatter, and three more sums give the destination's,
        // so the degeneracy test of scatter_degenerate costs no extra pass.
        double Z[4][6] = {{0}};
        double suu = 0, suv = 0, svv = 0;
        for (size_t k = 0; k < sel.size(); ++k) {
            const int64_t i = sel[k];
            const double wk = w ? w[k] : 1.0;
            const double x = P.x[i], y = P.y[i], u = P.u[i], v = P.v[i];
            suu += wk * u * u;
            suv += wk * u * v;
            svv += wk * v * v;
            const double pp[6] = {x * x, x * y, x, y * y, y, 1.0};
            const double c[4] = {wk, wk * u, wk * v, wk * (u * u + v * v)};
            for (int b = 0; b < 4; ++b)
                for (int e = 0; e < 6; ++e) Z[b][e] += c[b] * pp[e];
        }
        const double sw = Z[0][5];
        if (flat_scatter(sw, Z[0][2], Z[0][4], Z[0][0], Z[0][1], Z[0][3]) ||
            flat_scatter(sw, Z[1][5], Z[2][5], suu, suv, svv))
            return false;
        double M[81] = {0};
        static const int sym[3][3] = {{0, 1, 2}, {1, 3, 4}, {2, 4, 5}};
        for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) {
                const int e = sym[a][b];
                M[a * 9 + b] = M[(3 + a) * 9 + 3 + b] = Z[0][e];
                M[a * 9 + 6 + b] = M[(6 + b) * 9 + a] = -Z[1][e];
                M[(3 + a) * 9 + 6 + b] = M[(6 + b) * 9 + 3 + a] = -Z[2][e];
                M[(6 + a) * 9 + 6 + b] = Z[3][e];
            }
        if (!smallest_eigvec9(M, out.data())) return false;
        return scale_like_cv2(out);
    }

    // Squared ratio of the DLT's algebraic error to the transfer error.
    static double alg_scale(const double* h, const Pts& P, int64_t i) {
        const double d = h[6] * P.x[i] + h[7] * P.y[i] + h[8];
        return d * d;
    }
};

// ---------------------------------------------------------------- fundamental
// [u x, u y, u, v x, v y, v, x, y, 1]: the row of dst^T F src = 0 (row-major F).
inline void epipolar_row(const Pts& P, int64_t i, double* r) {
    const double x = P.x[i], y = P.y[i], u = P.u[i], v = P.v[i];
    r[0] = u * x;
    r[1] = u * y;
    r[2] = u;
    r[3] = v * x;
    r[4] = v * y;
    r[5] = v;
    r[6] = x;
    r[7] = y;
    r[8] = 1.0;
}

// AᵀA of a row-major 3x3 matrix: its eigenvectors are A's right singular
// vectors (the rank-2 and essential projections start from them).
inline void ata3(const double* A, double* out) {
    for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) {
            double s = 0;
            for (int k = 0; k < 3; ++k) s += A[3 * k + a] * A[3 * k + b];
            out[3 * a + b] = s;
        }
}

// Scale a 3x3 matrix to unit Frobenius norm; false (untouched) when its
// norm is zero or not finite.
inline bool unit_norm(Vec9& M) {
    double n = 0;
    for (double e : M) n += e * e;
    n = std::sqrt(n);
    if (!(n > 0) || !std::isfinite(n)) return false;
    for (double& e : M) e /= n;
    return true;
}

// The nearest rank-2 matrix (smallest singular value removed), unit norm.
bool rank2_unit(Vec9& F) {
    double FtF[9];
    ata3(F.data(), FtF);
    double ev[3], V[9];
    jacobi<3>(FtF, ev, V);
    const double v2[3] = {V[0], V[3], V[6]};
    // F (I - v2 v2^T): F's smallest right singular direction removed.
    for (int a = 0; a < 3; ++a) {
        const double fv = F[3 * a] * v2[0] + F[3 * a + 1] * v2[1] + F[3 * a + 2] * v2[2];
        for (int b = 0; b < 3; ++b) F[3 * a + b] -= fv * v2[b];
    }
    return unit_norm(F);
}

// Real roots of c3 t^3 + c2 t^2 + c1 t + c0 (c3 != 0), Newton-polished.
int cubic_roots(double c3, double c2, double c1, double c0, double* t) {
    const double a = c2 / c3, b = c1 / c3, c = c0 / c3;
    const double q = (a * a - 3 * b) / 9, r = (2 * a * a * a - 9 * a * b + 27 * c) / 54;
    int k;
    if (r * r < q * q * q) {
        const double th = std::acos(std::max(-1.0, std::min(1.0, r / std::sqrt(q * q * q))));
        const double sq = -2 * std::sqrt(q);
        t[0] = sq * std::cos(th / 3) - a / 3;
        t[1] = sq * std::cos((th + 2 * M_PI) / 3) - a / 3;
        t[2] = sq * std::cos((th - 2 * M_PI) / 3) - a / 3;
        k = 3;
    } else {
        const double A = -std::copysign(std::cbrt(std::fabs(r) + std::sqrt(r * r - q * q * q)), r);
        const double B = A != 0 ? q / A : 0;
        t[0] = A + B - a / 3;
        k = 1;
        // A double root (discriminant at rounding level) counts twice, as
        // the numpy solver's complex pair with a tiny imaginary part does.
        if (std::fabs(A - B) <= 1e-7 * std::max(1.0, std::fabs(A + B))) {
            t[1] = -0.5 * (A + B) - a / 3;
            k = 2;
        }
    }
    for (int i = 0; i < k; ++i) {
        for (int it = 0; it < 2; ++it) {
            const double f = ((t[i] + a) * t[i] + b) * t[i] + c;
            const double df = (3 * t[i] + 2 * a) * t[i] + b;
            if (df != 0) t[i] -= f / df;
        }
    }
    return k;
}

// Sampson's terms of the correspondence (x, y) -> (u, v) under F (or E in
// normalized coordinates): the algebraic error e = [u v 1] F [x y 1]^T and
// the squared norm den of its gradient, so that e^2 / den is the squared
// Sampson distance. Inline and branch-free: the vectorized scoring loops
// call it.
inline void sampson_terms(const double* f, double x, double y, double u, double v, double& e,
                          double& den) {
    const double l0 = f[0] * x + f[1] * y + f[2], l1 = f[3] * x + f[4] * y + f[5],
                 l2 = f[6] * x + f[7] * y + f[8];
    const double m0 = f[0] * u + f[3] * v + f[6], m1 = f[1] * u + f[4] * v + f[7];
    e = u * l0 + v * l1 + l2;
    den = l0 * l0 + l1 * l1 + m0 * m0 + m1 * m1;
}

struct FModel {
    static constexpr int m = 7;
    static constexpr int fit_size = 8;
    static constexpr int solutions = 3;
    static constexpr int prefilter_points = 0;
    static constexpr bool radial = false;  // Sampson distances are 1-D

    // 7-point pencil: the null space from a 7x7 solve, then the cubic.
    static int minimal(const Pts& P, const int64_t* id, Vec9* out, double) {
        for (int a = 0; a < 7; ++a)
            for (int b = a + 1; b < 7; ++b) {
                const int64_t i = id[a], j = id[b];
                const double ds = (P.x[i] - P.x[j]) * (P.x[i] - P.x[j]) +
                                  (P.y[i] - P.y[j]) * (P.y[i] - P.y[j]);
                const double dd = (P.u[i] - P.u[j]) * (P.u[i] - P.u[j]) +
                                  (P.v[i] - P.v[j]) * (P.v[i] - P.v[j]);
                if (ds < 1e-18 || dd < 1e-18) return 0;  // one keypoint matched twice
            }
        double A[7][9];
        for (int a = 0; a < 7; ++a) epipolar_row(P, id[a], A[a]);
        // Solve A[:, :7] X = -A[:, 7:9] by Gaussian elimination, partial pivoting.
        double amax = 0;
        for (auto& row : A)
            for (double e : row) amax = std::max(amax, std::fabs(e));
        for (int c = 0; c < 7; ++c) {
            int p = c;
            for (int r = c + 1; r < 7; ++r)
                if (std::fabs(A[r][c]) > std::fabs(A[p][c])) p = r;
            if (!(std::fabs(A[p][c]) > 1e-13 * amax)) return 0;
            if (p != c)
                for (int k = 0; k < 9; ++k) std::swap(A[p][k], A[c][k]);
            for (int r = 0; r < 7; ++r) {
                if (r == c) continue;
                const double f = A[r][c] / A[c][c];
                if (f == 0) continue;
                for (int k = c; k < 9; ++k) A[r][k] -= f * A[c][k];
            }
        }
        Vec9 F1{}, F2{};
        for (int r = 0; r < 7; ++r) {
            F1[r] = -A[r][7] / A[r][r];
            F2[r] = -A[r][8] / A[r][r];
        }
        F1[7] = 1;
        F2[8] = 1;
        Vec9 Fs, Fd;
        for (int k = 0; k < 9; ++k) {
            Fs[k] = F1[k] + F2[k];
            Fd[k] = F1[k] - F2[k];
        }
        const double k3 = det3(F1.data()), k0 = det3(F2.data());
        const double s = det3(Fs.data()) - k3 - k0, dm = det3(Fd.data()) - k3 + k0;
        double cf[4] = {k0, 0.5 * (s + dm), 0.5 * (s - dm), k3};  // increasing powers
        const bool flip = std::fabs(k0) > std::fabs(k3);
        if (flip) {
            std::swap(cf[0], cf[3]);
            std::swap(cf[1], cf[2]);
        }
        const double cmax = std::max({std::fabs(cf[0]), std::fabs(cf[1]), std::fabs(cf[2]),
                                      std::fabs(cf[3])});
        if (!(std::fabs(cf[3]) > 1e-14 * cmax)) return 0;
        double t[3];
        const int k = cubic_roots(cf[3], cf[2], cf[1], cf[0], t);
        int n_out = 0;
        for (int i = 0; i < k; ++i) {
            Vec9& F = out[n_out];
            for (int e = 0; e < 9; ++e) F[e] = flip ? F1[e] + t[i] * F2[e] : t[i] * F1[e] + F2[e];
            if (unit_norm(F)) ++n_out;
        }
        return n_out;
    }

    static double sq_one(const double* f, const Pts& P, int64_t i) {
        double e, den;
        sampson_terms(f, P.x[i], P.y[i], P.u[i], P.v[i], e, den);
        return den > 0 ? e * e / den : kInf;
    }

    // sq_one of the points [j0, j1) into e[j0..j1), in a loop that vectorizes.
    static void sq_range(const double* f, const Pts& P, int64_t j0, int64_t j1, double* e) {
        const double* px = P.x.data();
        const double* py = P.y.data();
        const double* pu = P.u.data();
        const double* pv = P.v.data();
#pragma omp simd
        for (int64_t i = j0; i < j1; ++i) {
            double err, den;
            sampson_terms(f, px[i], py[i], pu[i], pv[i], err, den);
            e[i] = den > 0 ? err * err / den : kInf;
        }
    }

    static void sq_all(const double* f, const Pts& P, double* r2) { sq_range(f, P, 0, P.n, r2); }

    // (Weighted) 8-point fit: smallest eigenvector of the moments, rank 2, unit norm.
    static bool fit(const Pts& P, const std::vector<int64_t>& sel, const double* w, Vec9& out) {
        if (sel.size() < 8) return false;
        double M[81] = {0};
        double r[9];
        for (size_t k = 0; k < sel.size(); ++k) {
            epipolar_row(P, sel[k], r);
            const double wk = w ? w[k] : 1.0;
            for (int a = 0; a < 9; ++a) {
                const double wa = wk * r[a];
                for (int b = a; b < 9; ++b) M[a * 9 + b] += wa * r[b];
            }
        }
        for (int a = 0; a < 9; ++a)
            for (int b = 0; b < a; ++b) M[a * 9 + b] = M[b * 9 + a];
        if (!smallest_eigvec9(M, out.data())) return false;
        return rank2_unit(out);
    }

    // Squared ratio of the algebraic error to the Sampson distance: its denominator.
    static double alg_scale(const double* f, const Pts& P, int64_t i) {
        double e, den;
        sampson_terms(f, P.x[i], P.y[i], P.u[i], P.v[i], e, den);
        return den;
    }
};

// `models._linalg.mixture_noise`: (sigma, inlier share) of squared residuals
// r2 within w2 by EM of Gaussian inliers (2-D norms when radial, 1-D
// distances otherwise) and uniform outliers, from variance var, at most
// `steps` steps; false with fewer than 8 residuals in the window.
bool mixture_noise(const std::vector<double>& r2, double w2, bool radial, double var, int64_t steps,
                   double& sigma, double& share) {
    std::vector<double> s;
    for (double e : r2)
        if (e <= w2) s.push_back(e);
    if (s.size() < 8) return false;
    const double p_out = radial ? 1.0 / w2 : 1.0 / std::sqrt(w2);
    share = 0.5;
    for (int64_t it = 0; it < steps; ++it) {
        const double c = radial ? 0.5 / var : std::sqrt(2.0 / (M_PI * var));
        double total = 0, moment = 0;
        for (double e : s) {
            const double w_in = share * std::exp(e * (-0.5 / var)) * c;
            const double w = w_in / (w_in + (1.0 - share) * p_out);
            total += w;
            moment += w * e;
        }
        if (!(total > 0)) return false;
        const double nw = moment / total * (radial ? 0.5 : 1.0);
        share = std::min(std::max(total / static_cast<double>(s.size()), 1e-3), 1.0 - 1e-3);
        const bool done = std::abs(nw - var) <= 1e-6 * var;
        var = std::max(nw, 1e-300);
        if (done) break;
    }
    sigma = std::sqrt(var);
    return true;
}

// `models._linalg.mixture_loglik`: the log-likelihood of every residual
// under the mixture `mixture_noise` fits (those beyond w2 are outliers of
// the same uniform density); false without a fit or a positive w2.
bool mixture_loglik(const std::vector<double>& r2, double w2, bool radial, double var, int64_t steps,
                    double& ll) {
    if (!(w2 > 0)) return false;
    double sigma, share;
    if (!mixture_noise(r2, w2, radial, var, steps, sigma, share)) return false;
    const double v = sigma * sigma;
    const double p_out = radial ? 1.0 / w2 : 1.0 / std::sqrt(w2);
    const double c = (radial ? 0.5 / v : std::sqrt(2.0 / (M_PI * v))) * share;
    const double floor = (1.0 - share) * p_out;
    ll = 0;
    int64_t beyond = 0;
    for (double e : r2) {
        if (e <= w2)
            ll += std::log(std::exp(e * (-0.5 / v)) * c + floor);
        else
            ++beyond;
    }
    ll += static_cast<double>(beyond) * std::log(floor);
    return true;
}

#include "sampson_lm.hpp"
#include "essential.hpp"

// ------------------------------------------------------ fundamental polish
// `models.fundamental._Rank2Manifold` as a `sampson_lm` state:
// F = U diag(1, s, 0) Vᵀ, a rotation increment of U and of V (both on the
// right) and a step of the singular-value ratio s.
struct FState {
    sampson_lm::Mat3 U, Vt;
    double s;
    Vec9 matrix() const {
        Vec9 F;
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) F[3 * i + j] = U.a[3 * i] * Vt.a[j] + s * U.a[3 * i + 1] * Vt.a[3 + j];
        return F;
    }
    void prepare() {}
    Vec9 perturbed(int j, double eps) const {
        double step[7] = {};
        step[j] = eps;
        return retracted(step).matrix();
    }
    FState retracted(const double* step) const {
        using namespace sampson_lm;
        const Mat3 Rv = exp_so3(step + 3);
        const Mat3 RvT{{Rv.a[0], Rv.a[3], Rv.a[6], Rv.a[1], Rv.a[4], Rv.a[7], Rv.a[2], Rv.a[5], Rv.a[8]}};
        return FState{mul(U, exp_so3(step)), mul(RvT, Vt), s + step[6]};
    }
};

// `refine_fundamental`: F polished on the rank-2 manifold (unit norm in
// `out`); false when F is not finite or not of rank 2.
inline bool refine_fundamental(const Vec9& F0, const Pts& P, double c, int iterations, double tol,
                               Vec9& out) {
    for (double e : F0)
        if (!std::isfinite(e)) return false;
    sampson_lm::Mat3 U, Vt;
    double sv[2];
    if (!sampson_lm::rank2_frame(F0, U, Vt, sv) || !(sv[1] > 1e-12 * sv[0])) return false;
    FState state{U, Vt, sv[1] / sv[0]};
    std::vector<double> r;
    sampson_lm::residuals(state.matrix().data(), P, r);
    sampson_lm::Cols keep;  // the points that can matter during the polish
    for (int64_t i = 0; i < P.n; ++i)
        if (std::fabs(r[i]) <= 2.0 * c) keep.push(P, i);
    state = sampson_lm::polish<7>(state, keep, c, iterations, tol);
    out = state.matrix();
    return unit_norm(out);
}

// The noise scale (over the threshold) whose error distribution, truncated
// at the threshold, has median q (the inliers' median residual over the
// threshold): residuals are 2-D norms (Rayleigh) for homographies and 1-D
// distances (half-normal) for F. Large when q nears the value of a
// distribution flat up to the threshold (no scale visible below it).
template <class Model>
double truncated_scale(double q) {
    auto cdf = [](double r) {  // r = residual / sigma
        return Model::radial ? -std::expm1(-0.5 * r * r) : std::erf(r * std::sqrt(0.5));
    };
    double lo = 1e-3, hi = 1e3;
    for (int it = 0; it < 60; ++it) {
        const double s = std::sqrt(lo * hi);
        // Median of the truncated law at scale s: cdf(q/s) vs half of cdf(1/s).
        if (cdf(q / s) > 0.5 * cdf(1.0 / s)) lo = s; else hi = s;
    }
    return std::sqrt(lo * hi);
}

// --------------------------------------------------------------------- loop
// `engine_fast._ambiguity` for more than kAmbiguityExact hypotheses: the
// second over the first singular value of the affinity with Gram matrix G
// (M x M, row-major), x its dominant eigenvector. The same Rayleigh-Ritz
// step on the same Krylov space of the deflated D = G - l1 x x^T (dimension
// kAmbiguityKrylov, started from ones orthogonal to x), built by Lanczos
// with full reorthogonalization; the largest eigenvalue of its tridiagonal
// matrix by Sturm bisection. numpy's version costs 0.1 ms a fit.
// `_lean_native.ambiguity` (`engine_fast._ambiguity` calls it), compiled
// per instruction set like the loop: 56 -> about 15 us at 96 hypotheses.
constexpr int64_t kAmbiguityKrylov = 10;

double krylov_ambiguity(const double* G, const std::vector<double>& x, int64_t M) {
    if (M < 2) return 0.0;
    auto dot = [M](const double* p, const double* q) {
        double s = 0;
#pragma omp simd reduction(+ : s)
        for (int64_t a = 0; a < M; ++a) s += p[a] * q[a];
        return s;
    };
    double l1 = 0;
    for (int64_t a = 0; a < M; ++a) l1 += x[a] * dot(&G[a * M], x.data());
    if (!(l1 > 0)) return 0.0;
    const int64_t k = std::min<int64_t>(M - 1, kAmbiguityKrylov);
    std::vector<double> Q(k * M), y(M, 1.0), w(M);
    double xy = 0;
    for (int64_t a = 0; a < M; ++a) xy += x[a];
    for (int64_t a = 0; a < M; ++a) y[a] -= xy * x[a];
    std::vector<double> alpha, beta;
    double scale = 0;
    for (int64_t a = 0; a < M; ++a) scale = std::max(scale, std::abs(G[a * M + a]));
    for (int64_t j = 0; j < k; ++j) {
        // Orthogonalize against x and the basis so far, twice (Lanczos loses
        // orthogonality in rounding; the Krylov space is what counts).
        for (int pass = 0; pass < 2; ++pass) {
            const double cx = dot(x.data(), y.data());
            for (int64_t a = 0; a < M; ++a) y[a] -= cx * x[a];
            for (int64_t i = 0; i < j; ++i) {
                const double* q = &Q[i * M];
                const double c = dot(q, y.data());
                for (int64_t a = 0; a < M; ++a) y[a] -= c * q[a];
            }
        }
        const double nrm = std::sqrt(dot(y.data(), y.data()));
        if (j > 0) {
            if (!(nrm > 1e-13 * std::max(scale, 1e-300))) break;  // an invariant subspace
            beta.push_back(nrm);
        } else if (!(nrm > 0)) {
            return 0.0;
        }
        double* q = &Q[j * M];
        for (int64_t a = 0; a < M; ++a) q[a] = y[a] / nrm;
        // w = D q = G q - l1 x (x . q); G q four rows at a time (four
        // independent sums per load of q: one sum chains every addition).
        const double xq = dot(x.data(), q);
        int64_t a = 0;
        for (; a + 4 <= M; a += 4) {
            const double* g0 = &G[a * M];
            const double* g1 = g0 + M;
            const double* g2 = g1 + M;
            const double* g3 = g2 + M;
            double s0 = 0, s1 = 0, s2 = 0, s3 = 0;
#pragma omp simd reduction(+ : s0, s1, s2, s3)
            for (int64_t b = 0; b < M; ++b) {
                s0 += g0[b] * q[b];
                s1 += g1[b] * q[b];
                s2 += g2[b] * q[b];
                s3 += g3[b] * q[b];
            }
            w[a] = s0 - l1 * x[a] * xq;
            w[a + 1] = s1 - l1 * x[a + 1] * xq;
            w[a + 2] = s2 - l1 * x[a + 2] * xq;
            w[a + 3] = s3 - l1 * x[a + 3] * xq;
        }
        for (; a < M; ++a) w[a] = dot(&G[a * M], q) - l1 * x[a] * xq;
        alpha.push_back(dot(q, w.data()));
        y = w;
    }
    const int64_t m = static_cast<int64_t>(alpha.size());
    if (m == 0) return 0.0;
    // Largest eigenvalue of the tridiagonal (alpha, beta): bisection on the
    // Sturm count inside the Gershgorin interval.
    double lo = std::numeric_limits<double>::infinity(), hi = -lo;
    for (int64_t i = 0; i < m; ++i) {
        const double r = (i > 0 ? std::abs(beta[i - 1]) : 0.0) + (i + 1 < m ? std::abs(beta[i]) : 0.0);
        lo = std::min(lo, alpha[i] - r);
        hi = std::max(hi, alpha[i] + r);
    }
    auto below = [&](double mu) {  // eigenvalues < mu
        int64_t count = 0;
        double d = 1.0;
        for (int64_t i = 0; i < m; ++i) {
            d = alpha[i] - mu - (i > 0 ? beta[i - 1] * beta[i - 1] / d : 0.0);
            if (d == 0.0) d = -1e-300;
            if (d < 0) ++count;
        }
        return count;
    };
    for (int it = 0; it < 200 && hi - lo > 1e-15 * std::max(std::abs(hi), std::abs(lo)); ++it) {
        const double mid = 0.5 * (lo + hi);
        if (below(mid) == m) hi = mid; else lo = mid;
    }
    const double l2 = 0.5 * (lo + hi);
    return std::min(std::sqrt(std::max(l2, 0.0) / l1), 1.0);
}

struct Config {
    double t2, score_width, log_miss, degeneracy_tol;
    int64_t max_iters, max_draw_factor, first, stage, spectral_rows, max_empty_draws, max_refits;
    int64_t lo_inner, lo_sample_factor;
    std::vector<double> lo_widening;
    double polish_domain_min, polish_domain_max, polish_tukey;
    int64_t polish_steps;
    double widen_maps, widen_sigmas, widen_f_max, noise_window;
    int64_t noise_em_steps, widen_inner;
    int64_t loglik_em_steps, loglik_points;  // `_map_loglik`: EM steps, matches at most
    double hard_share;
    int64_t round_growth;
    int64_t parallax_h_samples, parallax_pairs;
    double parallax_plane_share;
    double guide_share;
    double line_ratio;
    int64_t line_spread, line_others, line_grown;
    double uncertain_sds;  // `_complete_uncertain`: deviations past the threshold, matches tried
    int64_t uncertain_tried;
    int64_t validity_samples;  // `_inlier_validity`: samples of the inliers
    int f_polish_steps;  // F's last polish: Levenberg-Marquardt steps and tolerance
    double f_polish_tol;
    epolish::SearchConfig search;  // E only: the final five-point search (rounds 0: none)
    bool last_pass = true;  // return the last spectral pass (the estimators' diagnostics)
};

struct Best {
    double score = -kInf;
    Vec9 params{};
    std::vector<double> r2;
    bool valid = false;
};

// MSAC's truncated quadratic, over every point or over those `keep` marks.
double consensus(const double* r2, int64_t n, double t2, double width, const char* keep = nullptr) {
    const double inv = 1.0 / (t2 * width * width);
    double s = 0;
    for (int64_t i = 0; i < n; ++i) {
        if (keep && !keep[i]) continue;
        const double q = 1.0 - r2[i] * inv;
        if (q > 0) s += q;
    }
    return s;
}

std::vector<int64_t> where_le(const std::vector<double>& r2, double t2) {
    // Branch-free compaction into a buffer of the full size, then trimmed.
    std::vector<int64_t> out(r2.size());
    size_t k = 0;
    for (size_t i = 0; i < r2.size(); ++i) {
        out[k] = static_cast<int64_t>(i);
        k += r2[i] <= t2;
    }
    out.resize(k);
    return out;
}

// `_inlier_scale`: the inliers' noise scale from their (upper) median
// residual, allowing for the truncation at the threshold; -1 with fewer
// than 5 inliers.
template <class Model>
double inlier_scale(const std::vector<double>& r2, double t2) {
    const double t = std::sqrt(t2);
    std::vector<double> r;
    for (double e : r2)
        if (e <= t2) r.push_back(std::sqrt(e));
    if (r.size() < 5) return -1.0;
    std::nth_element(r.begin(), r.begin() + r.size() / 2, r.end());
    return t * truncated_scale<Model>(r[r.size() / 2] / t);
}

// `_polish_width`: where the polish's biweight reaches zero. Tukey's
// 4.685 noise scales, the scale estimated from the inliers' median residual
// (allowing for their truncation at the threshold), within [lo, hi]
// thresholds: a data-driven width where a tight threshold hides half the
// inliers and a loose one admits near outliers.
template <class Model>
double polish_width(const std::vector<double>& r2, const Config& cfg) {
    const double t = std::sqrt(cfg.t2);
    const double sigma = inlier_scale<Model>(r2, cfg.t2);
    if (!(sigma >= 0)) return cfg.polish_domain_max * t;
    return std::min(std::max(cfg.polish_tukey * sigma, cfg.polish_domain_min * t),
                    cfg.polish_domain_max * t);
}

template <class Model>
struct Loop {
    const Pts& pts;
    const Pts& spec;
    const Config& cfg;
    Rng& rng;

    // `_refit_reselect`: inliers by residual, least squares on them, to a fixed point.
    void refit_reselect(Vec9& params, std::vector<double>& r2, double t2) const {
        std::vector<int64_t> sel = where_le(r2, t2);
        std::vector<double> r2n(pts.n);
        Vec9 nw;
        for (int64_t it = 0; it < cfg.max_refits; ++it) {
            if (static_cast<int64_t>(sel.size()) < Model::fit_size) break;
            if (!Model::fit(pts, sel, nullptr, nw)) break;
            Model::sq_all(nw.data(), pts, r2n.data());
            std::vector<int64_t> nsel = where_le(r2n, t2);
            if (nsel.size() < sel.size() / 2) break;  // ran away from its support
            params = nw;
            r2.swap(r2n);
            if (nsel == sel) break;
            sel.swap(nsel);
        }
    }

    double score(const std::vector<double>& r2) const {
        return consensus(r2.data(), pts.n, cfg.t2, cfg.score_width);
    }

    // `_local_optimize`: LO-RANSAC's inner fits through shrinking thresholds.
    Best local_optimize(const Best& cand) const {
        Best best = cand;
        std::vector<int64_t> inl = where_le(cand.r2, cfg.t2);
        const int64_t k = Model::fit_size;
        const int64_t n_in = static_cast<int64_t>(inl.size());
        if (n_in <= k) return best;
        const int64_t sub =
            std::min({n_in - 1, std::max<int64_t>(2 * k, n_in / 2), cfg.lo_sample_factor * k});
        std::vector<double> r2(pts.n);
        std::vector<int64_t> pick, sel;
        for (int64_t it = 0; it < cfg.lo_inner; ++it) {
            if (it == 0) {
                pick = inl;
            } else {
                // A partial Fisher-Yates shuffle of the inliers.
                std::vector<int64_t> pool = inl;
                for (int64_t j = 0; j < sub; ++j) {
                    const int64_t r = j + rng.below(n_in - j);
                    std::swap(pool[j], pool[r]);
                }
                pick.assign(pool.begin(), pool.begin() + sub);
                std::sort(pick.begin(), pick.end());
            }
            Vec9 params;
            if (!Model::fit(pts, pick, nullptr, params)) continue;
            Model::sq_all(params.data(), pts, r2.data());
            for (double widen : cfg.lo_widening) {
                sel = where_le(r2, cfg.t2 * widen * widen);
                if (static_cast<int64_t>(sel.size()) < k) break;
                Vec9 nw;
                if (!Model::fit(pts, sel, nullptr, nw)) break;
                params = nw;
                Model::sq_all(params.data(), pts, r2.data());
            }
            refit_reselect(params, r2, cfg.t2);
            const double s = score(r2);
            if (s > best.score) {
                best.score = s;
                best.params = params;
                best.r2 = r2;
            }
        }
        return best;
    }

    // `_polish`: IRLS under Tukey's biweight reaching zero at polish_domain thresholds.
    Best polish(const Best& cand) const {
        const double d = polish_width<Model>(cand.r2, cfg);
        const double dom2 = d * d;
        auto objective = [&](const std::vector<double>& r2) {
            double s = 0;
            for (double e : r2) {
                const double q = 1.0 - e / dom2;
                if (q > 0) s += q * q * q;
            }
            return s;
        };
        Vec9 params = cand.params;
        std::vector<double> r2 = cand.r2;
        double best_obj = objective(r2);
        bool improved = false;
        Vec9 best_p = params;
        std::vector<double> best_r2 = r2;
        std::vector<int64_t> dom;
        std::vector<double> w;
        for (int64_t step = 0; step < cfg.polish_steps; ++step) {
            dom = where_le(r2, dom2);
            if (static_cast<int64_t>(dom.size()) < Model::fit_size + 1) break;
            w.resize(dom.size());
            bool ok = true;
            for (size_t k = 0; k < dom.size(); ++k) {
                const double q = 1.0 - r2[dom[k]] / dom2;
                const double sc = Model::alg_scale(params.data(), pts, dom[k]);
                if (!(sc > 0)) {
                    ok = false;
                    break;
                }
                w[k] = q * q / sc;
            }
            if (!ok) break;
            Vec9 nw;
            if (!Model::fit(pts, dom, w.data(), nw)) break;
            Model::sq_all(nw.data(), pts, r2.data());
            const double obj = objective(r2);
            if (!(obj > best_obj)) break;
            const double rel = (obj - best_obj) / best_obj;
            best_obj = obj;
            best_p = nw;
            best_r2 = r2;
            params = nw;
            improved = true;
            if (rel < 1e-4) break;
        }
        if (!improved) return cand;
        Best out;
        out.valid = true;
        out.params = best_p;
        out.r2 = best_r2;
        out.score = score(out.r2);
        return out;
    }
};

// `_noise_scale`: the noise scale of the residuals within noise_window
// thresholds (`mixture_noise`); a negative value for "too few".
double noise_scale(const std::vector<double>& r2, double t2, bool radial, const Config& cfg) {
    double sigma, share;
    if (!mixture_noise(r2, t2 * cfg.noise_window * cfg.noise_window, radial, 0.25 * t2,
                       cfg.noise_em_steps, sigma, share))
        return -1.0;
    return sigma;
}

// `_map_loglik`: MLESAC's log-likelihood of a map's squared transfer errors,
// outliers uniform over the destination points' bounding box; -inf without
// a fit.
double map_loglik(const std::vector<double>& r2, const Pts& pts, const Config& cfg) {
    if (pts.n == 0) return -kInf;
    double u0 = kInf, u1 = -kInf, v0 = kInf, v1 = -kInf;
    for (int64_t i = 0; i < pts.n; ++i) {
        u0 = std::min(u0, pts.u[i]);
        u1 = std::max(u1, pts.u[i]);
        v0 = std::min(v0, pts.v[i]);
        v1 = std::max(v1, pts.v[i]);
    }
    // Above loglik_points matches, every k-th one (the same for both maps).
    const int64_t step = (pts.n + cfg.loglik_points - 1) / std::max<int64_t>(cfg.loglik_points, 1);
    std::vector<double> sub;
    if (step > 1)
        for (int64_t i = 0; i < pts.n; i += step) sub.push_back(r2[i]);
    double ll;
    if (!mixture_loglik(step > 1 ? sub : r2, (u1 - u0) * (v1 - v0) / M_PI, true, 0.25 * cfg.t2,
                        cfg.loglik_em_steps, ll))
        return -kInf;
    return ll;
}

// `_widen`: local optimization and polish of the winner at a widened
// threshold (the maps: widen_maps thresholds; F: widen_sigmas noise scales,
// at most widen_f_max thresholds). Only a search: the mask stays at t.
template <class Model>
Best widen(const Pts& pts, const Pts& spec, const Config& cfg, Rng& rng, const Best& best) {
    double k = cfg.widen_maps;
    if constexpr (!Model::radial) {
        const double sigma = noise_scale(best.r2, cfg.t2, false, cfg);
        if (!(sigma > 0)) return best;
        k = std::min(cfg.widen_sigmas * sigma / std::sqrt(cfg.t2), cfg.widen_f_max);
    }
    if (!(k > 1.0)) return best;
    Config wide = cfg;
    wide.t2 = cfg.t2 * k * k;
    wide.lo_inner = cfg.widen_inner;
    Loop<Model> wl{pts, spec, wide, rng};
    Best seed = best;
    seed.score = wl.score(best.r2);
    Best grown = wl.local_optimize(seed);
    if (!(grown.score > seed.score)) return best;
    Best out = wl.polish(grown);
    // A search near the winner, not a jump to another structure: the
    // result keeps at least half of the winner's support at the threshold
    // (refit_reselect's rule).
    int64_t had = 0, keeps = 0;
    for (int64_t i = 0; i < pts.n; ++i) {
        had += best.r2[i] <= cfg.t2;
        keeps += out.r2[i] <= cfg.t2;
    }
    if (keeps < had / 2) return best;
    out.score = consensus(out.r2.data(), pts.n, cfg.t2, cfg.score_width);  // at the threshold
    // A map that wins only at the widened threshold (a smaller consensus at
    // the threshold) must also explain the data better: MLESAC's likelihood.
    if constexpr (Model::radial) {
        if (!(out.score > best.score) && !(map_loglik(out.r2, pts, cfg) > map_loglik(best.r2, pts, cfg)))
            return best;
    }
    return out;
}

// Scatter of the points `sel` in one image (img 0: source, 1: destination):
// (mean of the two eigenvalues, half their difference) and the major axis.
void scatter2(const Pts& P, const std::vector<int64_t>& sel, int img, double& mean, double& dev,
              double axis[2]) {
    const std::vector<double>& X = img ? P.u : P.x;
    const std::vector<double>& Y = img ? P.v : P.y;
    double mx = 0, my = 0;
    for (int64_t i : sel) {
        mx += X[i];
        my += Y[i];
    }
    const double k = static_cast<double>(sel.size());
    mx /= k;
    my /= k;
    double a = 0, b = 0, c = 0;
    for (int64_t i : sel) {
        const double dx = X[i] - mx, dy = Y[i] - my;
        a += dx * dx;
        b += dx * dy;
        c += dy * dy;
    }
    mean = 0.5 * (a + c);
    dev = std::hypot(0.5 * (a - c), b);
    // Eigenvector of the larger eigenvalue mean + dev.
    const double l = mean + dev;
    double ex = b, ey = l - a;
    if (std::fabs(ex) + std::fabs(ey) < 1e-300 * (1.0 + std::fabs(l))) {
        ex = l - c;
        ey = b;
    }
    const double nrm = std::hypot(ex, ey);
    if (nrm > 0) {
        axis[0] = ex / nrm;
        axis[1] = ey / nrm;
    } else {
        axis[0] = 1.0;
        axis[1] = 0.0;
    }
}

// `_complete_line`: a near-collinear winner (scatter eigenvalue ratio below
// line_ratio in either image) completed by each other match. Spread subsets
// of m - 1 of its inliers along the line, each with one other match (at
// most line_others), give hypotheses; the strongest few whose raw consensus
// beats the winner's are grown, and one replaces the winner only when its
// consensus is larger (then polished and widened as the winner was).
Best complete_line(const Pts& pts, const Pts& spec, const Config& cfg, Rng& rng,
                   const Loop<HModel>& loop, const Best& best) {
    constexpr int m = HModel::m;
    const double t2 = cfg.t2;
    std::vector<int64_t> inl, out;
    for (int64_t i = 0; i < pts.n; ++i) (best.r2[i] <= t2 ? inl : out).push_back(i);
    if (static_cast<int64_t>(inl.size()) < std::max(m, 2) || out.empty()) return best;
    // Ordered along the major axis of the source, or of the destination
    // when that one is thin (the numpy port's rule).
    double proj_axis[2] = {1.0, 0.0};
    int proj_img = 0;
    bool thin = false;
    for (int img = 0; img < 2; ++img) {
        double mean, dev, axis[2];
        scatter2(pts, inl, img, mean, dev, axis);
        const bool t = !(mean + dev > 0) || mean - dev < cfg.line_ratio * (mean + dev);
        thin = thin || t;
        if (img == 0 || t) {
            proj_axis[0] = axis[0];
            proj_axis[1] = axis[1];
            proj_img = img;
        }
    }
    if (!thin) return best;
    const std::vector<double>& X = proj_img ? pts.u : pts.x;
    const std::vector<double>& Y = proj_img ? pts.v : pts.y;
    std::vector<std::pair<double, int64_t>> along(inl.size());
    for (size_t k = 0; k < inl.size(); ++k)
        along[k] = {X[inl[k]] * proj_axis[0] + Y[inl[k]] * proj_axis[1], inl[k]};
    std::stable_sort(along.begin(), along.end(),
                     [](const auto& a, const auto& b) { return a.first < b.first; });
    std::vector<int64_t> pick;
    const int64_t last = static_cast<int64_t>(along.size()) - 1;
    for (int64_t q = 0; q < cfg.line_spread; ++q) {
        const int64_t at = cfg.line_spread > 1
                               ? static_cast<int64_t>(std::nearbyint(static_cast<double>(q * last) /
                                                                     (cfg.line_spread - 1)))
                               : 0;
        if (pick.empty() || pick.back() != at) pick.push_back(at);
    }
    if (static_cast<int64_t>(out.size()) > cfg.line_others) {
        for (int64_t j = 0; j < cfg.line_others; ++j) {
            const int64_t r = j + rng.below(static_cast<int64_t>(out.size()) - j);
            std::swap(out[j], out[r]);
        }
        out.resize(cfg.line_others);
        std::sort(out.begin(), out.end());
    }
    const double inv_w2 = 1.0 / (t2 * cfg.score_width * cfg.score_width);
    auto raw_of = [&](const Vec9& h) {
        double s = 0;
        for (int64_t j = 0; j < pts.n; ++j) {
            const double q = 1.0 - HModel::sq_one(h.data(), pts, j) * inv_w2;
            if (q > 0) s += q;
        }
        return s;
    };
    double bar = 0;
    for (double e : best.r2) {
        const double q = 1.0 - e * inv_w2;
        if (q > 0) bar += q;
    }
    // The strongest line_grown hypotheses by raw consensus (earliest first on ties).
    std::vector<std::pair<double, Vec9>> top;
    const int64_t P = static_cast<int64_t>(pick.size());
    int64_t id[m];
    for (int64_t a = 0; a < P; ++a)
        for (int64_t b = a + 1; b < P; ++b)
            for (int64_t c = b + 1; c < P; ++c)
                for (int64_t o : out) {
                    id[0] = along[pick[a]].second;
                    id[1] = along[pick[b]].second;
                    id[2] = along[pick[c]].second;
                    id[3] = o;
                    Vec9 h;
                    if (!HModel::minimal(pts, id, &h, cfg.degeneracy_tol)) continue;
                    const double raw = raw_of(h);
                    size_t pos = top.size();
                    while (pos > 0 && top[pos - 1].first < raw) --pos;
                    if (pos >= static_cast<size_t>(cfg.line_grown)) continue;
                    top.insert(top.begin() + static_cast<std::ptrdiff_t>(pos), {raw, h});
                    if (static_cast<int64_t>(top.size()) > cfg.line_grown) top.pop_back();
                }
    Best grown = best;
    bool changed = false;
    std::vector<double> r2(pts.n);
    for (const auto& [raw, h] : top) {
        if (!(raw > bar)) continue;  // LO-RANSAC's rule: only a new raw best is grown
        Vec9 params = h;
        HModel::sq_all(params.data(), pts, r2.data());
        loop.refit_reselect(params, r2, t2);
        const double s = loop.score(r2);
        if (s > grown.score) {
            grown = loop.local_optimize(Best{s, params, r2, true});
            changed = true;
        }
    }
    if (!changed) return best;
    return widen<HModel>(pts, spec, cfg, rng, loop.polish(grown));
}

// Match i mapped by H: (u, v) and p = (x, y, 1) / w; false behind the camera.
inline bool h_map_point(const double* h, const Pts& P, int64_t i, double p[3], double& u, double& v) {
    const double x = P.x[i], y = P.y[i];
    const double w = h[6] * x + h[7] * y + h[8];
    if (!(w > 0)) return false;
    const double iw = 1.0 / w;
    u = (h[0] * x + h[1] * y + h[2]) * iw;
    v = (h[3] * x + h[4] * y + h[5]) * iw;
    p[0] = x * iw;
    p[1] = y * iw;
    p[2] = iw;
    return true;
}

// `_complete_uncertain`: matches outside the threshold where the winning
// homography only extrapolates (its first-order prediction deviation there,
// from the inliers' Jacobian and noise scale, exceeds the noise scale and
// leaves their residual within uncertain_sds deviations past the threshold)
// are each added to the inliers and refitted, least surprising first (at
// most uncertain_tried); a refit that explains its match replaces the winner
// only when its consensus is larger than the winner's and than its inliers'
// own refit (then grown, polished and widened as the winner was).
Best complete_uncertain(const Pts& pts, const Pts& spec, const Config& cfg, Rng& rng,
                        const Loop<HModel>& loop, const Best& best) {
    const double t2 = cfg.t2;
    std::vector<int64_t> inl, out;
    for (int64_t i = 0; i < pts.n; ++i) {
        if (best.r2[i] <= t2)
            inl.push_back(i);
        else if (std::isfinite(best.r2[i]))
            out.push_back(i);
    }
    const double sigma = inlier_scale<HModel>(best.r2, t2);
    if (out.empty() || static_cast<int64_t>(inl.size()) <= HModel::fit_size || !(sigma >= 0)) return best;
    const double* h = best.params.data();
    double hh = 0;
    for (int k = 0; k < 9; ++k) hh += h[k] * h[k];
    const double hs = 1.0 / std::sqrt(hh);
    // JᵀJ + ĥĥᵀ over the inliers, then its Cholesky factor. An inlier's
    // rows are [p, 0, -u p] and [0, p, -v p] with p = (x, y, 1) / w, so JᵀJ
    // has the DLT moments' blocks [[Z, 0, -Zu], [0, Z, -Zv], [-Zu, -Zv, Zr]]
    // with Z = Σ p pᵀ, Zu = Σ u p pᵀ, Zv = Σ v p pᵀ, Zr = Σ (u² + v²) p pᵀ.
    double Z[4][9] = {};
    for (int64_t i : inl) {
        double p[3], u, v;
        if (!h_map_point(h, pts, i, p, u, v)) return best;
        const double c[4] = {1.0, u, v, u * u + v * v};
        for (int a = 0; a < 3; ++a)
            for (int b = a; b < 3; ++b) {
                const double pp = p[a] * p[b];
                for (int k = 0; k < 4; ++k) Z[k][a * 3 + b] += c[k] * pp;
            }
    }
    double A[81];
    for (int a = 0; a < 9; ++a)
        for (int b = 0; b < 9; ++b) A[a * 9 + b] = h[a] * hs * h[b] * hs;
    for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) {
            const int e = a <= b ? a * 3 + b : b * 3 + a;
            A[a * 9 + b] += Z[0][e];
            A[(3 + a) * 9 + 3 + b] += Z[0][e];
            A[a * 9 + 6 + b] -= Z[1][e];
            A[(6 + a) * 9 + b] -= Z[1][e];
            A[(3 + a) * 9 + 6 + b] -= Z[2][e];
            A[(6 + a) * 9 + 3 + b] -= Z[2][e];
            A[(6 + a) * 9 + 6 + b] += Z[3][e];
        }
    for (int a = 0; a < 9; ++a)
        if (!std::isfinite(A[a * 9 + a])) return best;
    double* L = A;  // factorized in place
    if (!cholesky9(L)) return best;
    // C = (JᵀJ + ĥĥᵀ)⁻¹ = L⁻ᵀ L⁻¹. A match's rows [p, 0, -u p] and
    // [0, p, -v p] give j C jᵀ = pᵀ (C00 + C11) p - 2u pᵀ C02 p - 2v pᵀ C12 p
    // + (u² + v²) pᵀ C22 p with Cab C's 3 x 3 blocks: four 3 x 3 quadratic
    // forms a match, with no chain of dependent steps (two triangular solves
    // a match were a millisecond at 5000 outliers).
    double Li[81] = {0};
    for (int j = 0; j < 9; ++j) {
        Li[j * 9 + j] = 1.0 / L[j * 9 + j];
        for (int i = j + 1; i < 9; ++i) {
            double acc = 0;
            for (int k = j; k < i; ++k) acc += L[i * 9 + k] * Li[k * 9 + j];
            Li[i * 9 + j] = -acc / L[i * 9 + i];
        }
    }
    double C[81];
    for (int a = 0; a < 9; ++a)
        for (int b = 0; b < 9; ++b) {
            double acc = 0;
            for (int k = std::max(a, b); k < 9; ++k) acc += Li[k * 9 + a] * Li[k * 9 + b];
            C[a * 9 + b] = acc;
        }
    double Q[4][9];  // C00 + C11, C02, C12, C22 (3 x 3, row-major)
    for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) {
            Q[0][a * 3 + b] = C[a * 9 + b] + C[(3 + a) * 9 + 3 + b];
            Q[1][a * 3 + b] = C[a * 9 + 6 + b];
            Q[2][a * 3 + b] = C[(3 + a) * 9 + 6 + b];
            Q[3][a * 3 + b] = C[(6 + a) * 9 + 6 + b];
        }
    auto form = [](const double* M, const double* p) {
        double acc = 0;
        for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) acc += M[a * 3 + b] * p[a] * p[b];
        return acc;
    };
    const double t = std::sqrt(t2);
    std::vector<std::pair<double, int64_t>> near;  // (excess over deviation, match)
    for (int64_t j : out) {
        double p[3], u, v;
        if (!h_map_point(h, pts, j, p, u, v)) continue;
        const double q = form(Q[0], p) - 2.0 * u * form(Q[1], p) - 2.0 * v * form(Q[2], p) +
                         (u * u + v * v) * form(Q[3], p);
        const double sd = sigma * std::sqrt(std::max(q, 0.0));
        const double excess = std::sqrt(best.r2[j]) - t;
        // Only where the prediction is less certain than a measurement
        // (extrapolation): inside the inliers' span a match just past the
        // threshold is noise, not a model that could not reach it.
        if (sd > sigma && excess <= cfg.uncertain_sds * sd) near.push_back({excess / sd, j});
    }
    if (near.empty()) return best;
    std::stable_sort(near.begin(), near.end(),
                     [](const auto& a, const auto& b) { return a.first < b.first; });
    if (static_cast<int64_t>(near.size()) > cfg.uncertain_tried) near.resize(cfg.uncertain_tried);
    // A candidate must also beat the winner's own inliers refitted at the
    // threshold: after the widened search the winner's consensus there is
    // not the most its inliers give, and beating it says nothing of the match.
    Vec9 base = best.params;
    std::vector<double> r2 = best.r2;
    loop.refit_reselect(base, r2, t2);
    double to_beat = std::max(best.score, loop.score(r2));
    Best grown = best;
    bool changed = false;
    for (const auto& [z, j] : near) {
        std::vector<int64_t> sel = inl;
        sel.insert(std::lower_bound(sel.begin(), sel.end(), j), j);
        Vec9 params;
        // Only a refit that explains the match is worth growing.
        if (!HModel::fit(pts, sel, nullptr, params) || !(HModel::sq_one(params.data(), pts, j) <= t2))
            continue;
        HModel::sq_all(params.data(), pts, r2.data());
        loop.refit_reselect(params, r2, t2);
        const double s = loop.score(r2);
        if (s > to_beat) {
            grown = loop.local_optimize(Best{s, params, r2, true});
            to_beat = grown.score;
            changed = true;
        }
    }
    if (!changed) return best;
    return widen<HModel>(pts, spec, cfg, rng, loop.polish(grown));
}

// Raw dot products and sums of the kept affinity rows, kept across rounds:
// most rows survive a round, so only the new rows' products are computed.
struct GramCache {
    std::vector<double> D;  // K x K, row-major
    std::vector<double> sums;
    int64_t K = 0;

    // The Gram of the rows `A` (K_new x S), where row r was row `src[r]`
    // before (src[r] < K: products cached) or is new (src[r] >= K).
    void update(const std::vector<float>& A, const std::vector<int64_t>& src, int64_t S) {
        const int64_t k = static_cast<int64_t>(src.size());
        std::vector<double> N(k * k), ns(k);
        for (int64_t a = 0; a < k; ++a) {
            const float* ra = &A[a * S];
            if (src[a] < K) {
                ns[a] = sums[src[a]];
            } else {
                double sa = 0;
                for (int64_t j = 0; j < S; ++j) sa += ra[j];
                ns[a] = sa;
            }
            for (int64_t b = 0; b <= a; ++b) {
                if (src[a] < K && src[b] < K) {
                    N[a * k + b] = N[b * k + a] = D[src[a] * K + src[b]];
                    continue;
                }
                const float* rb = &A[b * S];
                float sf = 0.0f;
                // float products, summed in float32 lanes: the affinity is float32 anyway.
#pragma omp simd reduction(+ : sf)
                for (int64_t j = 0; j < S; ++j) sf += ra[j] * rb[j];
                N[a * k + b] = N[b * k + a] = sf;
            }
        }
        D.swap(N);
        sums.swap(ns);
        K = k;
    }
};

// Dominant singular pair of the (K, S) affinity A - chance with few rows,
// from its Gram matrix (`_dominant_pair`).
void dominant_pair(const std::vector<float>& A, const GramCache& gc, double chance, int64_t K,
                   int64_t S, std::vector<double>& u, std::vector<double>& v, double& sigma_out) {
    sigma_out = 0.0;
    // (a - c)·(b - c) = a·b - c (Σa + Σb) + c² S
    std::vector<double> G(K * K);
    for (int64_t a = 0; a < K; ++a)
        for (int64_t b = 0; b < K; ++b)
            G[a * K + b] = gc.D[a * K + b] - chance * (gc.sums[a] + gc.sums[b]) + chance * chance * S;
    double top = 0;
    for (int64_t a = 0; a < K; ++a) top = std::max(top, G[a * K + a]);
    u.assign(K, 1.0 / std::sqrt(static_cast<double>(std::max<int64_t>(K, 1))));
    v.assign(S, 0.0);
    if (!(top > 0)) return;
    for (double& g : G) g /= top;
    // Plain power iteration on the Gram matrix (K <= a hundred rows: each
    // step is K^2 work, far cheaper than the squarings the numpy loop uses
    // to save Python calls). Only the ranking of the indicator matters, and
    // close singular values (many near-identical good hypotheses) would make
    // convergence to rounding level slow: 100 steps at most (the ranking is
    // fixed after a few, as the numpy prototype measured).
    std::vector<double> x(K, 0.0), y(K);
    for (int64_t a = 0; a < K; ++a)
        for (int64_t b = 0; b < K; ++b) x[a] += G[a * K + b];
    double nrm = 0;
    for (double e : x) nrm += e * e;
    nrm = std::sqrt(nrm);
    if (nrm > 0) {
        for (double& e : x) e /= nrm;
        for (int it = 0; it < 100; ++it) {
            for (int64_t a = 0; a < K; ++a) {
                double s = 0;
                const double* ga = &G[a * K];
                const double* xb = x.data();
#pragma omp simd reduction(+ : s)
                for (int64_t b = 0; b < K; ++b) s += ga[b] * xb[b];
                y[a] = s;
            }
            nrm = 0;
            for (double e : y) nrm += e * e;
            nrm = std::sqrt(nrm);
            if (nrm == 0) break;
            double diff = 0;
            for (int64_t a = 0; a < K; ++a) {
                y[a] /= nrm;
                diff += (y[a] - x[a]) * (y[a] - x[a]);
            }
            x.swap(y);
            if (diff < 1e-12) break;
        }
    } else {
        x.assign(K, 1.0 / std::sqrt(static_cast<double>(K)));
    }
    double xGx = 0;
    for (int64_t a = 0; a < K; ++a) {
        double s = 0;
        for (int64_t b = 0; b < K; ++b) s += G[a * K + b] * x[b];
        xGx += x[a] * s;
    }
    const double sigma = std::sqrt(std::max(xGx * top, 0.0));
    sigma_out = sigma;
    u = x;
    double xs = 0;
    for (int64_t a = 0; a < K; ++a) {
        const float* ra = &A[a * S];
        xs += x[a];
        for (int64_t j = 0; j < S; ++j) v[j] += x[a] * ra[j];
    }
    for (double& e : v) e -= chance * xs;
    if (sigma > 0)
        for (double& e : v) e /= sigma;
}

// `_spectral_selection`: the joint prefix of [u; v] of greatest average consensus.
std::vector<int64_t> spectral_selection(const std::vector<double>& u, const std::vector<double>& v) {
    const int64_t m = static_cast<int64_t>(u.size()), total = m + static_cast<int64_t>(v.size());
    std::vector<int64_t> order(total);
    std::iota(order.begin(), order.end(), 0);
    auto val = [&](int64_t i) { return i < m ? u[i] : v[i - m]; };
    std::stable_sort(order.begin(), order.end(), [&](int64_t a, int64_t b) { return val(a) > val(b); });
    double c0 = 0, c1 = 0, bp = -kInf, bn = -kInf;
    int64_t kp = 0, kn = 0;
    for (int64_t k = 0; k < total; ++k) {
        const int64_t i = order[k];
        (i < m ? c0 : c1) += val(i);
        const double p = std::max(c0, 0.0) * std::max(c1, 0.0) / (k + 1);
        if (p >= bp) {
            bp = p;
            kp = k;
        }
    }
    c0 = c1 = 0;
    for (int64_t k = 0; k < total; ++k) {
        const int64_t i = order[total - 1 - k];
        (i < m ? c0 : c1) += val(i);
        const double q = std::min(c0, 0.0) * std::min(c1, 0.0) / (k + 1);
        if (q >= bn) {
            bn = q;
            kn = k;
        }
    }
    std::vector<int64_t> cols;
    if (bn > bp) {
        for (int64_t k = total - 1 - kn; k < total; ++k)
            if (order[k] >= m) cols.push_back(order[k] - m);
    } else {
        for (int64_t k = 0; k <= kp; ++k)
            if (order[k] >= m) cols.push_back(order[k] - m);
    }
    std::sort(cols.begin(), cols.end());
    return cols;
}

double samples_needed(int64_t count, int64_t n, int m, double log_miss, double validity = 1.0) {
    if (count <= 0) return kInf;
    const double eps = std::min(static_cast<double>(count) / n, 1.0);
    const double p = std::pow(eps, m) * validity;
    if (p >= 1.0) return 1.0;
    if (p <= 0.0) return kInf;
    return log_miss / std::log1p(-p);
}

// `_inlier_validity`: the share of validity_samples minimal samples of the
// inliers that give a hypothesis (at least one), from a generator of their
// own seeded by the inlier count (the loop's stream is not touched).
template <class Model>
double inlier_validity(const Pts& pts, const std::vector<double>& r2, const Config& cfg) {
    std::vector<int64_t> inl = where_le(r2, cfg.t2);
    constexpr int m = Model::m;
    const int64_t k = static_cast<int64_t>(inl.size());
    if (k < m || cfg.validity_samples <= 0) return 1.0;
    Rng local(static_cast<uint64_t>(k));
    Vec9 sols[Model::solutions];
    int64_t id[8];
    int64_t given = 0;
    for (int64_t r = 0; r < cfg.validity_samples; ++r) {
        distinct(local, k, m, id);
        for (int j = 0; j < m; ++j) id[j] = inl[id[j]];
        given += Model::minimal(pts, id, sols, cfg.degeneracy_tol) > 0;
    }
    return static_cast<double>(std::max<int64_t>(given, 1)) / static_cast<double>(cfg.validity_samples);
}

std::vector<int64_t> pool_sizes(int64_t n, int m, int64_t total) {
    // `_pool_sizes`: the progressive schedule from the best few to all.
    const int64_t start = std::min<int64_t>(n, std::max(2 * m, 8));
    const int64_t half = std::max<int64_t>(1, total / 2);
    std::vector<int64_t> head;
    if (n > start) {
        std::vector<double> fracs;
        if (half > 1) {
            const double step = 1.0 / (half - 1);
            for (int64_t i = 0; i < half - 1; ++i) fracs.push_back((i * step) * (i * step));
            fracs.push_back(1.0);
        } else {
            fracs.push_back(0.0);
        }
        const double ratio = static_cast<double>(n) / start;
        for (size_t i = 0; i < fracs.size() && static_cast<int64_t>(i) < total; ++i)
            head.push_back(std::min<int64_t>(
                std::max<int64_t>(static_cast<int64_t>(std::ceil(start * std::pow(ratio, fracs[i]))), m),
                n));
    } else {
        for (int64_t i = 0; i < std::min(half, total); ++i)
            head.push_back(std::min<int64_t>(std::max<int64_t>(start, m), n));
    }
    while (static_cast<int64_t>(head.size()) < total) head.push_back(n);
    return head;
}

// `_parallax_fundamental` and its use in `_lean_scgp`: F = [e']x H from a
// plane that explains most of F's inliers, judged off the plane.
void parallax(const Pts& pts, const Pts& spec, const std::vector<int64_t>* spec_idx,
              const Config& cfg, Rng& rng, Loop<FModel>& loop, Best& best) {
    std::vector<int64_t> fin = where_le(best.r2, cfg.t2);
    const int64_t n_in = static_cast<int64_t>(fin.size());
    if (n_in < 8) return;
    const int64_t rows = std::min(cfg.parallax_h_samples, 4 * n_in);
    const double th2 = cfg.t2 * 4.0;
    int64_t best_count = -1;
    Vec9 bestH{};
    int64_t id[4], gid[4];
    Vec9 Hs[1];
    for (int64_t r = 0; r < rows; ++r) {
        distinct(rng, n_in, 4, id);
        for (int k = 0; k < 4; ++k) gid[k] = fin[id[k]];
        if (!HModel::minimal(pts, gid, Hs, cfg.degeneracy_tol)) continue;
        int64_t c = 0;
        for (int64_t i : fin) c += HModel::sq_one(Hs[0].data(), pts, i) <= th2;
        if (c > best_count) {
            best_count = c;
            bestH = Hs[0];
        }
    }
    if (best_count < cfg.parallax_plane_share * n_in) return;
    Loop<HModel> hl{pts, spec, cfg, rng};
    std::vector<double> r2h(pts.n);
    HModel::sq_all(bestH.data(), pts, r2h.data());
    hl.refit_reselect(bestH, r2h, th2);
    std::vector<char> on(pts.n), off(pts.n);
    int64_t on_f = 0;
    std::vector<int64_t> offi;
    for (int64_t i = 0; i < pts.n; ++i) {
        on[i] = r2h[i] <= th2;
        off[i] = !on[i];
        if (on[i] && best.r2[i] <= cfg.t2) ++on_f;
        if (off[i]) offi.push_back(i);
    }
    if (on_f < cfg.parallax_plane_share * n_in) return;
    const int64_t n_off = static_cast<int64_t>(offi.size());
    if (n_off < 2) return;
    const int64_t n_pairs = std::min(cfg.parallax_pairs, n_off * (n_off - 1) / 2);
    const double* H = bestH.data();
    std::vector<char> off_spec(spec.n);
    for (int64_t j = 0; j < spec.n; ++j) off_spec[j] = off[spec_idx ? (*spec_idx)[j] : j];
    double best_off = -kInf;
    Vec9 start{};
    bool have = false;
    const double inv = 1.0 / cfg.t2;
    for (int64_t r = 0; r < n_pairs; ++r) {
        int64_t pr[2];
        distinct(rng, n_off, 2, pr);
        double L[2][3];
        for (int k = 0; k < 2; ++k) {
            const int64_t i = offi[pr[k]];
            const double hx[3] = {H[0] * pts.x[i] + H[1] * pts.y[i] + H[2],
                                  H[3] * pts.x[i] + H[4] * pts.y[i] + H[5],
                                  H[6] * pts.x[i] + H[7] * pts.y[i] + H[8]};
            const double xp[3] = {pts.u[i], pts.v[i], 1.0};
            L[k][0] = hx[1] * xp[2] - hx[2] * xp[1];
            L[k][1] = hx[2] * xp[0] - hx[0] * xp[2];
            L[k][2] = hx[0] * xp[1] - hx[1] * xp[0];
        }
        double e[3] = {L[0][1] * L[1][2] - L[0][2] * L[1][1], L[0][2] * L[1][0] - L[0][0] * L[1][2],
                       L[0][0] * L[1][1] - L[0][1] * L[1][0]};
        const double en = std::sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
        if (!(en > 0)) continue;
        for (double& c : e) c /= en;
        const double ex[9] = {0, -e[2], e[1], e[2], 0, -e[0], -e[1], e[0], 0};
        Vec9 F;
        double fn = 0;
        for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) {
                double s = 0;
                for (int c = 0; c < 3; ++c) s += ex[3 * a + c] * H[3 * c + b];
                F[3 * a + b] = s;
                fn += s * s;
            }
        fn = std::sqrt(fn);
        if (!(fn > 0) || !std::isfinite(fn)) continue;
        for (double& c : F) c /= fn;
        double so = 0;
        for (int64_t j = 0; j < spec.n; ++j) {
            if (!off_spec[j]) continue;
            const double q = 1.0 - FModel::sq_one(F.data(), spec, j) * inv;
            if (q > 0) so += q;
        }
        if (so > best_off) {
            best_off = so;
            start = F;
            have = true;
        }
    }
    if (!have) return;
    std::vector<double> raw(pts.n);
    FModel::sq_all(start.data(), pts, raw.data());
    Vec9 refit = start;
    std::vector<double> refit_r2 = raw;
    loop.refit_reselect(refit, refit_r2, cfg.t2);
    const std::pair<Vec9*, std::vector<double>*> cands[2] = {{&start, &raw}, {&refit, &refit_r2}};
    for (const auto& c : cands) {
        if (consensus(c.second->data(), pts.n, cfg.t2, cfg.score_width, off.data()) >
            consensus(best.r2.data(), pts.n, cfg.t2, cfg.score_width, off.data())) {
            best.params = *c.first;
            best.r2 = *c.second;
            best.score = loop.score(best.r2);
        }
    }
}

// Hypotheses a strided prefilter keeps at the least, and the share kept
// (`_PRESCORE_MIN_KEEP`, `_PRESCORE_KEEP`).
constexpr size_t kPrescoreMinKeep = 24;
constexpr double kPrescoreKeep = 0.25;

// `_strided_prefilter`: for models with many solutions per sample, only the
// best quarter of a round's hypotheses by MSAC (squared width `w2`) on
// evenly spaced points of the spectral set are scored on all of it, in
// their drawn order (Nistér's preemptive test, with a fixed share).
template <class Model>
void prefilter(const Pts& spec, double w2, std::vector<Vec9>& hyps) {
    const size_t k = hyps.size();
    const size_t keep = std::max(kPrescoreMinKeep, static_cast<size_t>(std::ceil(kPrescoreKeep * k)));
    const int64_t points = Model::prefilter_points;
    if (k <= keep || spec.n <= 2 * points) return;
    const int64_t step = spec.n / points;
    const double inv = 1.0 / w2;
    std::vector<double> q(k);
    for (size_t h = 0; h < k; ++h) {
        double s = 0;
        for (int64_t j = 0; j < spec.n; j += step) {
            const double e = 1.0 - Model::sq_one(hyps[h].data(), spec, j) * inv;
            if (e > 0) s += e;
        }
        q[h] = s;
    }
    std::vector<size_t> idx(k);
    std::iota(idx.begin(), idx.end(), 0);
    std::nth_element(idx.begin(), idx.begin() + (keep - 1), idx.end(), [&](size_t a, size_t b) {
        return q[a] > q[b] || (q[a] == q[b] && a < b);
    });
    idx.resize(keep);
    std::sort(idx.begin(), idx.end());
    std::vector<Vec9> kept(keep);
    for (size_t r = 0; r < keep; ++r) kept[r] = hyps[idx[r]];
    hyps.swap(kept);
}

template <class Model>
py::tuple run_loop(const Pts& pts, const Pts& spec, const std::vector<int64_t>* spec_idx,
                   const Config& cfg, Rng& rng, std::vector<int64_t> order,
                   const py::object& prior_fn) {
    constexpr int m = Model::m;
    const int64_t n_spec = spec.n;
    const double t2 = cfg.t2;
    const double gain = std::min(-2.0 / t2, -1e-30);
    const double msac_inv = 1.0 / (t2 * cfg.score_width * cfg.score_width);
    Loop<Model> loop{pts, spec, cfg, rng};
    std::vector<int64_t> pools;
    if (!order.empty()) pools = pool_sizes(n_spec, m, cfg.first);
    bool prior_done = prior_fn.is_none();
    std::vector<float> keep;  // kept affinity rows, K x n_spec
    std::vector<double> keep_msac;
    std::vector<Vec9> keep_params;
    std::vector<double> u_last;
    double sigma_last = 0.0;
    double best_raw = -kInf;
    std::vector<double> guide_cdf;
    const double guide_share = cfg.guide_share;
    const int64_t guide_every = guide_share > 0 ? std::max<int64_t>(1, static_cast<int64_t>(1.0 / guide_share + 0.5)) : 1;
    GramCache gram;
    int64_t K = 0;
    double chance = 0;
    bool have_chance = false;
    Best best;
    std::vector<double> v_last;
    int64_t drawn = 0, size = cfg.first, n_guided = 0, valid = 0;
    Vec9 validity_of{};  // the best whose inlier validity is `validity`
    double validity = 1.0;
    bool have_validity = false;
    // max_iters counts the samples that give a hypothesis (cv2's
    // iterations); F counts every sample. All draws are capped too.
    constexpr bool one_solution = Model::solutions == 1;
    const int64_t max_draws = cfg.max_draw_factor * cfg.max_iters;
    std::vector<double> r2(pts.n);
    Vec9 sols[Model::solutions];
    int64_t id[8];
    while (valid < cfg.max_iters && drawn < max_draws) {
        const double rate = drawn ? static_cast<double>(valid) / static_cast<double>(drawn) : 1.0;
        const double left = std::ceil(static_cast<double>(cfg.max_iters - valid) /
                                      std::max(rate, 1.0 / static_cast<double>(cfg.max_draw_factor)));
        size = std::max<int64_t>(
            1, std::min<int64_t>({size, static_cast<int64_t>(left), max_draws - drawn}));
        std::vector<Vec9> hyps;
        for (int64_t r = 0; r < size; ++r) {
            if (!pools.empty()) {
                distinct(rng, pools[std::min<int64_t>(r, pools.size() - 1)], m, id);
                for (int k = 0; k < m; ++k) id[k] = order[id[k]];
            } else if (!guide_cdf.empty() && r % guide_every == 0) {
                guided(rng, guide_cdf, m, id);
                ++n_guided;
            } else {
                distinct(rng, n_spec, m, id);
            }
            const int ns = Model::minimal(spec, id, sols, cfg.degeneracy_tol);
            if (one_solution && valid + static_cast<int64_t>(hyps.size()) >= cfg.max_iters) continue;
            for (int s = 0; s < ns; ++s) hyps.push_back(sols[s]);
        }
        drawn += size;
        valid += one_solution ? static_cast<int64_t>(hyps.size()) : size;
        pools.clear();
        order.clear();
        if constexpr (Model::prefilter_points > 0) prefilter<Model>(spec, cfg.t2 * cfg.score_width * cfg.score_width, hyps);
        if (!hyps.empty()) {
            const int64_t Kn = static_cast<int64_t>(hyps.size());
            // The spectral step sees the hypotheses of greatest MSAC
            // consensus; a hypothesis's kernel row is only computed when it
            // can enter that set (every row of the first round, which
            // also gives the chance level).
            double admit = -kInf;
            if (K >= cfg.spectral_rows)
                admit = *std::min_element(keep_msac.begin(), keep_msac.end());
            std::vector<double> e(n_spec), support;
            double best_msac = -kInf;
            int64_t strongest = 0;
            // A hypothesis matters if it can enter the spectral set or be
            // grown (beat every raw consensus before it): scoring stops as
            // soon as even all remaining points could not lift it that far
            // (exact, not a statistical test; only when the spectral set is
            // every point, so that its consensus is the raw one).
            const double bail = have_chance && !spec_idx ? std::min(admit, best_raw) : -kInf;
            for (int64_t k = 0; k < Kn; ++k) {
                double ms = 0;
                bool cut = false;
                // Blocks of residuals computed in one vectorized pass each.
                constexpr int64_t block = 64;
                for (int64_t j0 = 0; j0 < n_spec; j0 += block) {
                    const int64_t j1 = std::min(n_spec, j0 + block);
                    Model::sq_range(hyps[k].data(), spec, j0, j1, e.data());
                    double part = 0;
#pragma omp simd reduction(+ : part)
                    for (int64_t j = j0; j < j1; ++j) {
                        const double q = 1.0 - e[j] * msac_inv;
                        part += q > 0 ? q : 0.0;
                    }
                    ms += part;
                    if (ms + static_cast<double>(n_spec - j1) <= bail) {
                        cut = true;
                        break;
                    }
                }
                if (cut) continue;
                if (ms > best_msac) {
                    best_msac = ms;
                    strongest = k;
                }
                if (have_chance && !(ms > admit)) continue;
                double sup = 0;
                const size_t off = keep.size();
                keep.resize(off + n_spec);
                for (int64_t j = 0; j < n_spec; ++j) {
                    // exp(-30) is below float32's resolution of a row sum.
                    const double z = gain * e[j];
                    const float g = z > -30.0 ? std::exp(static_cast<float>(z)) : 0.0f;
                    keep[off + j] = g;
                    sup += g;
                }
                support.push_back(sup);
                keep_msac.push_back(ms);
                keep_params.push_back(hyps[k]);
                ++K;
            }
            if (!have_chance) {
                // The median over the first round's hypotheses of each one's
                // mean affinity: what agreement by chance looks like.
                std::vector<double> srt = support;
                std::sort(srt.begin(), srt.end());
                const size_t k = srt.size();
                chance = 0.5 / n_spec * (srt[(k - 1) / 2] + srt[k / 2]);
                have_chance = true;
            }
            // Rows [0, gram.K) were kept last round; the rest are this round's.
            std::vector<int64_t> idx(K);
            std::iota(idx.begin(), idx.end(), 0);
            if (K > cfg.spectral_rows) {
                std::nth_element(idx.begin(), idx.begin() + cfg.spectral_rows, idx.end(),
                                 [&](int64_t a, int64_t b) { return keep_msac[a] > keep_msac[b]; });
                idx.resize(cfg.spectral_rows);
                std::sort(idx.begin(), idx.end());
                std::vector<float> nk(cfg.spectral_rows * n_spec);
                std::vector<double> ns(cfg.spectral_rows);
                std::vector<Vec9> np_(cfg.spectral_rows);
                for (int64_t r = 0; r < cfg.spectral_rows; ++r) {
                    std::copy(&keep[idx[r] * n_spec], &keep[idx[r] * n_spec] + n_spec, &nk[r * n_spec]);
                    ns[r] = keep_msac[idx[r]];
                    np_[r] = keep_params[idx[r]];
                }
                keep.swap(nk);
                keep_msac.swap(ns);
                keep_params.swap(np_);
                K = cfg.spectral_rows;
            }
            gram.update(keep, idx, n_spec);
            std::vector<double> u, v;
            dominant_pair(keep, gram, chance, K, n_spec, u, v, sigma_last);
            double su = 0;
            for (double e : u) su += e;
            for (double e : v) su += e;
            if (su < 0) {
                for (double& e : u) e = -e;
                for (double& e : v) e = -e;
            }
            v_last = v;
            if (guide_share > 0) {
                // SCGP's point indicator guides a share of the next round's
                // samples (a tenth of its mass spread uniformly, so that a
                // wrong pass can be corrected).
                guide_cdf.assign(n_spec, 0.0);
                double tot = 0;
                for (int64_t j = 0; j < n_spec; ++j) tot += std::max(v[j], 0.0);
                double acc = 0;
                for (int64_t j = 0; j < n_spec; ++j) {
                    acc += tot > 0 ? 0.9 * std::max(v[j], 0.0) / tot + 0.1 / n_spec : 1.0 / n_spec;
                    guide_cdf[j] = acc;
                }
            }
            u_last = u;
            std::vector<int64_t> selected = spectral_selection(u, v);
            Vec9 seed;
            const bool have_seed = static_cast<int64_t>(selected.size()) >= Model::fit_size &&
                                   Model::fit(spec, selected, nullptr, seed);
            for (int c = 0; c < 2; ++c) {
                if (c == 0 && !have_seed) continue;
                Vec9 start = c == 0 ? seed : hyps[strongest];
                Model::sq_all(start.data(), pts, r2.data());
                if (c == 1) {
                    // LO-RANSAC's trigger: a minimal-sample hypothesis is grown
                    // when its raw consensus beats every raw one before it (a
                    // raw fit never reaches the grown best's score).
                    const double raw = loop.score(r2);
                    if (raw <= best_raw) continue;
                    best_raw = raw;
                }
                loop.refit_reselect(start, r2, t2);
                const double s = loop.score(r2);
                if (!best.valid || s > best.score) {
                    best = loop.local_optimize(Best{s, start, r2, true});
                }
            }
        }
        if (!best.valid) {
            if (drawn >= cfg.max_empty_draws) break;  // degenerate: no sample gives a model
            size = cfg.stage;
            continue;
        }
        int64_t count = 0;
        for (double e : best.r2) count += e <= t2;
        double need = samples_needed(count, pts.n, m, cfg.log_miss);
        // RANSAC's bound is for uniform samples: the guided ones do not count.
        const int64_t uniform = drawn - n_guided;
        if constexpr (std::is_same_v<Model, HModel>) {
            // ... and for samples of inliers that give a model (checked only
            // when the bound is met: samples of spread inliers all do; once
            // per best, whose inliers alone decide it).
            if (uniform >= need) {
                if (!have_validity || validity_of != best.params) {
                    validity = inlier_validity<Model>(pts, best.r2, cfg);
                    validity_of = best.params;
                    have_validity = true;
                }
                need = samples_needed(count, pts.n, m, cfg.log_miss, validity);
            }
        }
        if (uniform >= need) break;
        if (!prior_done && count < cfg.hard_share * pts.n) {
            // A hard problem: one round progressive along the caller's
            // neighbourhood-consistency ranking (computed only now).
            prior_done = true;
            py::array_t<int64_t> o = prior_fn().cast<py::array_t<int64_t>>();
            order.assign(o.data(), o.data() + o.size());
            pools = pool_sizes(n_spec, m, cfg.stage * 4);
            size = cfg.stage * 4;
            continue;
        }
        const double per_uniform = guide_cdf.empty() ? 1.0 : 1.0 / (1.0 - 1.0 / guide_every);
        size = static_cast<int64_t>(
            std::min(std::max((need - uniform) * per_uniform, static_cast<double>(cfg.stage)),
                     static_cast<double>(cfg.round_growth * drawn)));
    }
    if (!best.valid) return py::make_tuple(py::none(), py::none(), py::none(), valid);
    if constexpr (std::is_same_v<Model, FModel>) {
        parallax(pts, spec, spec_idx, cfg, rng, loop, best);
    }
    best = widen<Model>(pts, spec, cfg, rng, loop.polish(best));
    if constexpr (std::is_same_v<Model, HModel>) {
        best = complete_line(pts, spec, cfg, rng, loop, best);
        best = complete_uncertain(pts, spec, cfg, rng, loop, best);
    }
    // `_adopt`: the mask follows a final polished model unless it keeps
    // fewer than `least` inliers (then the winner stands).
    auto adopt = [&](const Vec9& M, int64_t least) {
        std::vector<double> r2(pts.n);
        Model::sq_all(M.data(), pts, r2.data());
        int64_t count = 0;
        for (double e : r2) count += e <= cfg.t2;
        if (count < least) return;
        best.params = M;
        best.r2.swap(r2);
    };
    if constexpr (std::is_same_v<Model, FModel>) {
        // `_fundamental_polish`: at least the 8-point fit's points.
        Vec9 F;
        if (refine_fundamental(best.params, pts, polish_width<Model>(best.r2, cfg), cfg.f_polish_steps,
                               cfg.f_polish_tol, F))
            adopt(F, Model::fit_size);
    }
    if constexpr (std::is_same_v<Model, EModel>) {
        // The final five-point search and polish on the manifold: at least five points.
        if (cfg.search.rounds > 0)
            adopt(epolish::local_five_point(best.params, pts, std::sqrt(cfg.t2), rng, cfg.search), 5);
    }
    py::array_t<double> params(9);
    std::copy(best.params.begin(), best.params.end(), params.mutable_data());
    py::array_t<double> r2_out(pts.n);
    std::copy(best.r2.begin(), best.r2.end(), r2_out.mutable_data());
    // The last spectral pass, for the estimators' indicator and ambiguity:
    // u, v, sigma, the Gram matrix of A - chance and the kept hypotheses.
    py::dict last;
    if (cfg.last_pass && !u_last.empty() && static_cast<int64_t>(u_last.size()) == K) {
        py::array_t<double> v_out(static_cast<py::ssize_t>(v_last.size()));
        std::copy(v_last.begin(), v_last.end(), v_out.mutable_data());
        py::array_t<double> u_out(static_cast<py::ssize_t>(K));
        std::copy(u_last.begin(), u_last.end(), u_out.mutable_data());
        py::array_t<double> G_out({K, K});
        double* g = G_out.mutable_data();
        for (int64_t a = 0; a < K; ++a)
            for (int64_t b = 0; b < K; ++b)
                g[a * K + b] = gram.D[a * K + b] - chance * (gram.sums[a] + gram.sums[b]) +
                               chance * chance * n_spec;
        py::array_t<double> H_out({K, static_cast<int64_t>(9)});
        double* h = H_out.mutable_data();
        for (int64_t a = 0; a < K; ++a) std::copy(keep_params[a].begin(), keep_params[a].end(), h + 9 * a);
        last["u"] = u_out;
        last["v"] = v_out;
        last["sigma"] = sigma_last;
        last["G"] = G_out;
        last["H"] = H_out;
        last["chance"] = chance;
    }
    return py::make_tuple(params, r2_out, last, valid);
}

// The loop's constants and the call's budget (`_native_config`'s dict).
Config parse_config(const py::dict& c) {
    Config cfg;
    cfg.t2 = c["t2"].cast<double>();
    cfg.score_width = c["score_width"].cast<double>();
    cfg.log_miss = c["log_miss"].cast<double>();
    cfg.degeneracy_tol = c["degeneracy_tol"].cast<double>();
    cfg.max_iters = c["max_iters"].cast<int64_t>();
    cfg.max_draw_factor = c["max_draw_factor"].cast<int64_t>();
    cfg.first = c["first"].cast<int64_t>();
    cfg.stage = c["stage"].cast<int64_t>();
    cfg.spectral_rows = c["spectral_rows"].cast<int64_t>();
    cfg.max_empty_draws = c["max_empty_draws"].cast<int64_t>();
    cfg.max_refits = c["max_refits"].cast<int64_t>();
    cfg.lo_inner = c["lo_inner"].cast<int64_t>();
    cfg.lo_sample_factor = c["lo_sample_factor"].cast<int64_t>();
    cfg.lo_widening = c["lo_widening"].cast<std::vector<double>>();
    cfg.polish_domain_min = c["polish_domain_min"].cast<double>();
    cfg.polish_domain_max = c["polish_domain_max"].cast<double>();
    cfg.polish_tukey = c["polish_tukey"].cast<double>();
    cfg.polish_steps = c["polish_steps"].cast<int64_t>();
    cfg.widen_maps = c["widen_maps"].cast<double>();
    cfg.widen_sigmas = c["widen_sigmas"].cast<double>();
    cfg.widen_f_max = c["widen_f_max"].cast<double>();
    cfg.noise_window = c["noise_window"].cast<double>();
    cfg.noise_em_steps = c["noise_em_steps"].cast<int64_t>();
    cfg.loglik_em_steps = c["loglik_em_steps"].cast<int64_t>();
    cfg.loglik_points = c["loglik_points"].cast<int64_t>();
    cfg.widen_inner = c["widen_inner"].cast<int64_t>();
    cfg.hard_share = c["hard_share"].cast<double>();
    cfg.round_growth = c["round_growth"].cast<int64_t>();
    cfg.parallax_h_samples = c["parallax_h_samples"].cast<int64_t>();
    cfg.parallax_pairs = c["parallax_pairs"].cast<int64_t>();
    cfg.parallax_plane_share = c["parallax_plane_share"].cast<double>();
    cfg.guide_share = c["guide_share"].cast<double>();
    cfg.line_ratio = c["line_ratio"].cast<double>();
    cfg.line_spread = c["line_spread"].cast<int64_t>();
    cfg.line_others = c["line_others"].cast<int64_t>();
    cfg.line_grown = c["line_grown"].cast<int64_t>();
    cfg.uncertain_sds = c["uncertain_sds"].cast<double>();
    cfg.uncertain_tried = c["uncertain_tried"].cast<int64_t>();
    cfg.validity_samples = c["validity_samples"].cast<int64_t>();
    cfg.f_polish_steps = c["f_polish_steps"].cast<int>();
    cfg.f_polish_tol = c["f_polish_tol"].cast<double>();
    if (c.contains("search_rounds")) {
        cfg.search.samples = c["search_samples"].cast<int64_t>();
        cfg.search.polish = c["search_polish"].cast<int64_t>();
        cfg.search.rounds = c["search_rounds"].cast<int64_t>();
        cfg.search.widen = c["search_widen"].cast<double>();
        cfg.search.width = c["search_width"].cast<double>();
    } else {
        cfg.search.rounds = 0;
    }
    if (c.contains("last_pass")) cfg.last_pass = c["last_pass"].cast<bool>();
    return cfg;
}

py::tuple run(const std::string& model, py::array_t<double, py::array::c_style | py::array::forcecast> data,
              py::array_t<int64_t, py::array::c_style | py::array::forcecast> spec_idx,
              py::array_t<int64_t, py::array::c_style | py::array::forcecast> order, uint64_t seed,
              py::object prior_fn, py::dict c) {
    if (data.ndim() != 2 || data.shape(1) != 4) throw std::invalid_argument("data must be (N, 4)");
    const Config cfg = parse_config(c);
    const int64_t n = data.shape(0);
    Pts pts(data.data(), n, nullptr);
    std::vector<int64_t> sidx(spec_idx.data(), spec_idx.data() + spec_idx.size());
    const bool sub = !sidx.empty();
    Pts spec = sub ? Pts(data.data(), static_cast<int64_t>(sidx.size()), sidx.data()) : Pts();
    std::vector<int64_t> ord(order.data(), order.data() + order.size());
    Rng rng(seed);
    if (model == "homography")
        return run_loop<HModel>(pts, sub ? spec : pts, sub ? &sidx : nullptr, cfg, rng, ord, prior_fn);
    if (model == "fundamental")
        return run_loop<FModel>(pts, sub ? spec : pts, sub ? &sidx : nullptr, cfg, rng, ord, prior_fn);
    if (model == "essential")
        return run_loop<EModel>(pts, sub ? spec : pts, sub ? &sidx : nullptr, cfg, rng, ord, prior_fn);
    throw std::invalid_argument("model must be 'homography', 'fundamental' or 'essential'");
}

// `fit_correspondences`' path for H, F and E on every point in one call:
// the float64 working copy [src | dst], `_pair_frame`'s normalization (E:
// `_identity_frame`, the coordinates as given) and the loop (`run`'s contract from there on; `order`: the first round's
// progressive order along the caller's scores, or empty). The Python
// glue of those steps took 45-70 us per call, a third of a 20-200-match
// homography. Returns None when a coordinate is NaN or infinite or a column
// sum overflows (the caller's own path says which; nothing is drawn from
// `rng` then; `rng` may also be the seed itself, an int); (None, None,
// None, 0, {}, None, None) when every point coincides in one image; otherwise
// (params or None, inlier mask or None, frame (sa, sb, cx, cy, cu, cv),
// samples drawn, the last pass, the working-frame data, pixels): params in
// the working frame (None: no model), the mask None when it holds fewer
// than `min_inliers` points (or H's map in pixels is not finite), and for
// H that map (None for F and E, which Python maps). The last pass is
// returned when the config's "last_pass" asks for it.
py::object fit_pairs(const std::string& model, py::array_t<double, py::array::c_style | py::array::forcecast> src,
                     py::array_t<double, py::array::c_style | py::array::forcecast> dst, double threshold,
                     bool common_scale, int64_t min_inliers,
                     py::array_t<int64_t, py::array::c_style | py::array::forcecast> order, py::object rng_in,
                     py::object prior_fn, py::dict c) {
    if (model != "homography" && model != "fundamental" && model != "essential")
        throw std::invalid_argument("model must be 'homography', 'fundamental' or 'essential'");
    if (src.ndim() != 2 || src.shape(1) != 2 || dst.ndim() != 2 || dst.shape(1) != 2 ||
        dst.shape(0) != src.shape(0))
        throw std::invalid_argument("src and dst must both have shape (N, 2)");
    const int64_t n = src.shape(0);
    if (n < 1) throw std::invalid_argument("src and dst must hold at least one point");
    py::array_t<double> data({n, static_cast<int64_t>(4)});
    double* d = data.mutable_data();
    const double* a = src.data();
    const double* b = dst.data();
    double sums[4] = {0.0, 0.0, 0.0, 0.0};
    for (int64_t i = 0; i < n; ++i) {
        double* r = d + 4 * i;
        r[0] = a[2 * i];
        r[1] = a[2 * i + 1];
        r[2] = b[2 * i];
        r[3] = b[2 * i + 1];
        for (int k = 0; k < 4; ++k) sums[k] += r[k];
    }
    if (!std::isfinite(sums[0] + sums[1] + sums[2] + sums[3])) return py::none();
    const bool identity = model == "essential";
    if (identity) {
        // `_identity_frame`: normalized camera coordinates as given (a
        // centred or scaled frame would make E a general rank-2 matrix).
        double lo[4], hi[4];
        for (int k = 0; k < 4; ++k) lo[k] = hi[k] = d[k];
        for (int64_t i = 1; i < n; ++i)
            for (int k = 0; k < 4; ++k) {
                lo[k] = std::min(lo[k], d[4 * i + k]);
                hi[k] = std::max(hi[k], d[4 * i + k]);
            }
        const bool spread_a = hi[0] > lo[0] || hi[1] > lo[1];
        const bool spread_b = hi[2] > lo[2] || hi[3] > lo[3];
        if (!(spread_a && spread_b))
            return py::make_tuple(py::none(), py::none(), py::none(), 0, py::dict(), py::none(), py::none());
    }
    // `_pair_frame`: each image centred and scaled to unit RMS spread.
    double mean[4] = {0.0, 0.0, 0.0, 0.0}, sq[4] = {0.0, 0.0, 0.0, 0.0};
    double sa = 1.0, sb = 1.0;
    if (!identity) {
        for (int k = 0; k < 4; ++k) mean[k] = sums[k] * (1.0 / static_cast<double>(n));
        for (int64_t i = 0; i < n; ++i)
            for (int k = 0; k < 4; ++k) {
                const double e = d[4 * i + k] - mean[k];
                d[4 * i + k] = e;
                sq[k] += e * e;
            }
        const double ra = std::sqrt((sq[0] + sq[1]) / static_cast<double>(n));
        const double rb = std::sqrt((sq[2] + sq[3]) / static_cast<double>(n));
        if (!(ra > 0 && rb > 0))  // every point coincides in one image
            return py::make_tuple(py::none(), py::none(), py::none(), 0, py::dict(), py::none(), py::none());
        sa = 1.0 / ra;
        sb = 1.0 / rb;
        if (common_scale) sa = sb = 1.0 / std::max(ra, rb);
        for (int64_t i = 0; i < n; ++i) {
            double* r = d + 4 * i;
            r[0] *= sa;
            r[1] *= sa;
            r[2] *= sb;
            r[3] *= sb;
        }
    }
    Config cfg = parse_config(c);
    const double t = threshold * sb;
    // `_lean_scgp_in_frame`'s guards: t² neither overflows nor underflows.
    cfg.t2 = std::min(std::max(t * t, 1e-38), 1e300);
    Pts pts(d, n, nullptr);
    // `_native_loop.run`'s seed, drawn at the same point of the caller's
    // stream (or that draw itself, when the caller knows it: an int).
    const uint64_t seed =
        py::isinstance<py::int_>(rng_in)
            ? rng_in.cast<uint64_t>()
            : rng_in.attr("integers")(0, py::int_(std::numeric_limits<int64_t>::max())).cast<uint64_t>();
    Rng rng(seed);
    py::object prior = py::none();
    if (!prior_fn.is_none()) {
        // The prior ranks the working-frame points (computed only on hard problems).
        prior = py::cpp_function([prior_fn, data]() { return prior_fn(data); });
    }
    py::tuple out;
    std::vector<int64_t> ord(order.data(), order.data() + order.size());
    if (model == "homography")
        out = run_loop<HModel>(pts, pts, nullptr, cfg, rng, ord, prior);
    else if (model == "fundamental")
        out = run_loop<FModel>(pts, pts, nullptr, cfg, rng, ord, prior);
    else
        out = run_loop<EModel>(pts, pts, nullptr, cfg, rng, ord, prior);
    py::tuple frame = py::make_tuple(sa, sb, mean[0], mean[1], mean[2], mean[3]);
    if (out[0].is_none()) return py::make_tuple(py::none(), py::none(), frame, out[3], out[2], data, py::none());
    // `_native_result`'s mask: the inliers at the threshold, at least `min_inliers`.
    py::array_t<double> r2 = out[1].cast<py::array_t<double>>();
    const double* e = r2.data();
    py::array_t<bool> mask(n);
    bool* mk = mask.mutable_data();
    int64_t count = 0;
    for (int64_t i = 0; i < n; ++i) {
        mk[i] = e[i] <= cfg.t2;
        count += mk[i];
    }
    if (count < min_inliers) return py::make_tuple(out[0], py::none(), frame, out[3], out[2], data, py::none());
    py::object px = py::none();
    if (model == "homography") {
        // `_h_to_pixels`: Tb^-1 (H Ta), scaled as cv2 scales it (None when
        // that fails or is not finite).
        using sampson_lm::Mat3;
        py::array_t<double> hp = out[0].cast<py::array_t<double>>();
        Mat3 H;
        std::copy(hp.data(), hp.data() + 9, H.a);
        const Mat3 ta{{sa, 0.0, -sa * mean[0], 0.0, sa, -sa * mean[1], 0.0, 0.0, 1.0}};
        const Mat3 tbi{{1.0 / sb, 0.0, mean[2], 0.0, 1.0 / sb, mean[3], 0.0, 0.0, 1.0}};
        const Mat3 M = sampson_lm::mul(tbi, sampson_lm::mul(H, ta));
        Vec9 P;
        std::copy(M.a, M.a + 9, P.begin());
        double total = 0;
        const bool ok = scale_like_cv2(P);
        for (double x : P) total += x;
        // A map that is not finite is no model: no mask, as for too few inliers.
        if (!(ok && std::isfinite(total)))
            return py::make_tuple(out[0], py::none(), frame, out[3], out[2], data, py::none());
        py::array_t<double> pa({static_cast<int64_t>(3), static_cast<int64_t>(3)});
        std::copy(P.begin(), P.end(), pa.mutable_data());
        px = pa;
    }
    return py::make_tuple(out[0], mask, frame, out[3], out[2], data, px);
}

// The k nearest other points of each of `n` points (`xy`, row stride
// `stride`), by squared distance, ties to the lower index: row i of the
// result. A uniform grid of about two points per cell, searched ring by ring
// around each point's cell until no unvisited cell can hold a nearer point:
// exact, and O(n k) on matches spread over an image (a brute-force scan is
// n² distance tests: 4 ms at 900 matches against 0.2 ms).
std::vector<int64_t> nearest(const double* xy, int64_t n, int64_t stride, int k) {
    std::vector<int64_t> out(static_cast<size_t>(n * k));
    std::vector<double> px(n), py(n);
    double x0 = kInf, y0 = kInf, x1 = -kInf, y1 = -kInf;
    for (int64_t j = 0; j < n; ++j) {
        px[j] = xy[j * stride];
        py[j] = xy[j * stride + 1];
        x0 = std::min(x0, px[j]);
        x1 = std::max(x1, px[j]);
        y0 = std::min(y0, py[j]);
        y1 = std::max(y1, py[j]);
    }
    const double wx = x1 - x0, wy = y1 - y0;
    // Square cells holding about two points each over the bounding box (a
    // line of points gets cells along its length).
    double cell = std::sqrt(std::max(wx * wy, 0.0) * 2.0 / static_cast<double>(n));
    cell = std::max(cell, std::max(wx, wy) * 2.0 / static_cast<double>(n));
    if (!(cell > 0) || !std::isfinite(cell)) cell = 1.0;
    const int64_t gx = std::min<int64_t>(static_cast<int64_t>(wx / cell) + 1, 4 * n + 1);
    const int64_t gy = std::min<int64_t>(static_cast<int64_t>(wy / cell) + 1, 4 * n + 1);
    auto cx = [&](double x) {
        return std::min<int64_t>(std::max<int64_t>(static_cast<int64_t>((x - x0) / cell), 0), gx - 1);
    };
    auto cy = [&](double y) {
        return std::min<int64_t>(std::max<int64_t>(static_cast<int64_t>((y - y0) / cell), 0), gy - 1);
    };
    // Points bucketed by cell (counting sort), ascending index within a cell.
    std::vector<int64_t> start(static_cast<size_t>(gx * gy + 1), 0), members(n), cell_of(n);
    for (int64_t j = 0; j < n; ++j) {
        cell_of[j] = cy(py[j]) * gx + cx(px[j]);
        ++start[cell_of[j] + 1];
    }
    for (int64_t c = 0; c < gx * gy; ++c) start[c + 1] += start[c];
    {
        std::vector<int64_t> fill(start.begin(), start.end() - 1);
        for (int64_t j = 0; j < n; ++j) members[fill[cell_of[j]]++] = j;
    }
    std::vector<double> bd(k + 1);
    std::vector<int64_t> bi(k + 1);
    for (int64_t i = 0; i < n; ++i) {
        const double x = px[i], y = py[i];
        const int64_t ci = cx(x), cj = cy(y);
        // A sorted list of the k best by (distance, index).
        int have = 0;
        auto offer = [&](int64_t j) {
            const double dx = px[j] - x, dy = py[j] - y;
            const double e = dx * dx + dy * dy;
            if (have == k && !(e < bd[k - 1] || (e == bd[k - 1] && j < bi[k - 1]))) return;
            int pos = have < k ? have++ : k - 1;
            while (pos > 0 && (bd[pos - 1] > e || (bd[pos - 1] == e && bi[pos - 1] > j))) {
                bd[pos] = bd[pos - 1];
                bi[pos] = bi[pos - 1];
                --pos;
            }
            bd[pos] = e;
            bi[pos] = j;
        };
        const int64_t rings = std::max(gx, gy);
        for (int64_t r = 0; r <= rings; ++r) {
            // Cells outside ring r - 1 are at least (r - 1) cells away from
            // the point's own cell, so at distance >= (r - 1) * cell.
            if (have == k && r >= 1) {
                const double reach = static_cast<double>(r - 1) * cell;
                if (bd[k - 1] < reach * reach) break;
            }
            const int64_t a0 = ci - r, a1 = ci + r, b0 = cj - r, b1 = cj + r;
            for (int64_t b = std::max<int64_t>(b0, 0); b <= std::min(b1, gy - 1); ++b) {
                const bool edge_row = b == b0 || b == b1;
                for (int64_t a = std::max<int64_t>(a0, 0); a <= std::min(a1, gx - 1); ++a) {
                    if (!edge_row && a != a0 && a != a1) {
                        a = std::max<int64_t>(a, a1 - 1);  // skip the inside of the ring
                        continue;
                    }
                    const int64_t c = b * gx + a;
                    for (int64_t q = start[c]; q < start[c + 1]; ++q)
                        if (members[q] != i) offer(members[q]);
                }
            }
        }
        for (int q = 0; q < k; ++q) out[static_cast<size_t>(i * k + q)] = bi[q];
    }
    return out;
}

// neighbourhood_consistency of scgp_robust.hypotheses on (N, 4) rows
// [x, y, u, v]: the share of each row's k nearest sources that are also
// among its k nearest destinations.
[[maybe_unused]] py::array_t<double> consistency(
    py::array_t<double, py::array::c_style | py::array::forcecast> data, int k) {
    if (data.ndim() != 2 || data.shape(1) != 4) throw std::invalid_argument("data must be (N, 4)");
    const int64_t n = data.shape(0);
    if (k < 1 || k > n - 1) throw std::invalid_argument("k must be in [1, N - 1]");
    const double* d = data.data();
    std::vector<int64_t> a, b;
    {
        py::gil_scoped_release release;
        a = nearest(d, n, 4, k);
        b = nearest(d + 2, n, 4, k);
    }
    py::array_t<double> out(n);
    double* o = out.mutable_data();
    for (int64_t i = 0; i < n; ++i) {
        int shared = 0;
        for (int p = 0; p < k; ++p)
            for (int q = 0; q < k; ++q)
                if (a[static_cast<size_t>(i * k + p)] == b[static_cast<size_t>(i * k + q)]) {
                    ++shared;
                    break;
                }
        o[i] = static_cast<double>(shared) / static_cast<double>(k);
    }
    return out;
}

// The five-point solver on a batch of samples (`models.essential.five_point`'s
// contract): x1, x2 of shape (M, 5, 2) -> (E (K, 9), sample index (K,)).
[[maybe_unused]] py::tuple five_point(py::array_t<double, py::array::c_style | py::array::forcecast> x1,
                                      py::array_t<double, py::array::c_style | py::array::forcecast> x2) {
    if (x1.ndim() != 3 || x1.shape(1) != 5 || x1.shape(2) != 2 || x2.ndim() != 3 ||
        x2.shape(0) != x1.shape(0) || x2.shape(1) != 5 || x2.shape(2) != 2)
        throw std::invalid_argument("x1 and x2 must both have shape (M, 5, 2)");
    const int64_t M = x1.shape(0);
    const double* a = x1.data();
    const double* b = x2.data();
    std::vector<Vec9> sols;
    std::vector<int64_t> owner;
    {
        py::gil_scoped_release release;
        Vec9 out[10];
        for (int64_t s = 0; s < M; ++s) {
            double px[5], py_[5], qx[5], qy[5];
            for (int k = 0; k < 5; ++k) {
                px[k] = a[10 * s + 2 * k];
                py_[k] = a[10 * s + 2 * k + 1];
                qx[k] = b[10 * s + 2 * k];
                qy[k] = b[10 * s + 2 * k + 1];
            }
            const int n = five::solve(px, py_, qx, qy, out);
            for (int k = 0; k < n; ++k) {
                sols.push_back(out[k]);
                owner.push_back(s);
            }
        }
    }
    const auto K = static_cast<py::ssize_t>(sols.size());
    py::array_t<double> E({K, static_cast<py::ssize_t>(9)});
    py::array_t<int64_t> idx(K);
    double* e = E.mutable_data();
    for (py::ssize_t k = 0; k < K; ++k) std::copy(sols[k].begin(), sols[k].end(), e + 9 * k);
    std::copy(owner.begin(), owner.end(), idx.mutable_data());
    return py::make_tuple(E, idx);
}

}  // namespace

#endif  // SCGP_LEAN_CORE
