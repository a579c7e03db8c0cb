// Robust Levenberg-Marquardt on Sampson distances over a manifold of
// two-view matrices: `scgp_robust.models._sampson_lm`, compiled.
//
// The essential matrix (essential.hpp, `refine_c`) and the fundamental
// matrix (lean.cpp, `refine_fundamental`) end the same way: reweighted LM
// on Tukey's biweight of the signed Sampson distances over a minimal
// parametrization of their manifold, then again without the matches each
// holds only by its own leverage. A state type brings the manifold:
//   Vec9 matrix() const;                 the 3x3 model, row-major
//   void prepare();                      what the steps at the state need
//   Vec9 perturbed(int j, double eps) const;   eps along coordinate j
//   State retracted(const double* step) const; a full step (after prepare)
// and `polish<D>` does the rest. Included by lean.cpp after its point
// types (Pts, Vec9, kInf, sampson_terms).

namespace sampson_lm {

struct Mat3 {
    double a[9];
};

inline Mat3 mul(const Mat3& A, const Mat3& B) {
    Mat3 C;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            C.a[3 * i + j] = A.a[3 * i] * B.a[j] + A.a[3 * i + 1] * B.a[3 + j] + A.a[3 * i + 2] * B.a[6 + j];
    return C;
}

inline Mat3 skew(const double* v) { return Mat3{{0, -v[2], v[1], v[2], 0, -v[0], -v[1], v[0], 0}}; }

// Rodrigues' formula: exp of the rotation vector w.
inline Mat3 exp_so3(const double* w) {
    const double th = std::sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    Mat3 R{{1, 0, 0, 0, 1, 0, 0, 0, 1}};
    if (th < 1e-12) {
        const Mat3 K = skew(w);
        for (int i = 0; i < 9; ++i) R.a[i] += K.a[i];
        return R;
    }
    const double k[3] = {w[0] / th, w[1] / th, w[2] / th};
    const Mat3 K = skew(k), K2 = mul(K, K);
    const double s = std::sin(th), c = 1.0 - std::cos(th);
    for (int i = 0; i < 9; ++i) R.a[i] += s * K.a[i] + c * K2.a[i];
    return R;
}

// Signed Sampson distance of point i under E (inf where undefined).
inline double sampson(const double* E, double x, double y, double u, double v) {
    double e, den;
    sampson_terms(E, x, y, u, v, e, den);
    return den > 0 ? e / std::sqrt(den) : kInf;
}

// Points as four coordinate arrays (a subset of the loop's, for the polish).
struct Cols {
    std::vector<double> x, y, u, v;
    size_t size() const { return x.size(); }
    void push(const Pts& P, int64_t i) {
        x.push_back(P.x[i]);
        y.push_back(P.y[i]);
        u.push_back(P.u[i]);
        v.push_back(P.v[i]);
    }
    // Keep the points whose flag is set, in order.
    void keep_if(const std::vector<char>& ok) {
        size_t k = 0;
        for (size_t i = 0; i < x.size(); ++i) {
            if (!ok[i]) continue;
            x[k] = x[i];
            y[k] = y[i];
            u[k] = u[i];
            v[k] = v[i];
            ++k;
        }
        x.resize(k);
        y.resize(k);
        u.resize(k);
        v.resize(k);
    }
};

inline void residuals(const double* E, const double* X, const double* Y, const double* U,
                      const double* V, int64_t n, double* r) {
    for (int64_t i = 0; i < n; ++i) r[i] = sampson(E, X[i], Y[i], U[i], V[i]);
}

inline void residuals(const double* E, const Cols& c, std::vector<double>& r) {
    r.resize(c.size());
    residuals(E, c.x.data(), c.y.data(), c.u.data(), c.v.data(), static_cast<int64_t>(c.size()), r.data());
}

inline void residuals(const double* E, const Pts& P, std::vector<double>& r) {
    r.resize(P.n);
    residuals(E, P.x.data(), P.y.data(), P.u.data(), P.v.data(), P.n, r.data());
}

inline void cross3(const double* p, const double* q, double* o) {
    o[0] = p[1] * q[2] - p[2] * q[1];
    o[1] = p[2] * q[0] - p[0] * q[2];
    o[2] = p[0] * q[1] - p[1] * q[0];
}

// M = U diag(sv[0], sv[1], 0) Vᵀ with det U = det V = 1: the right singular
// vectors from Mᵀ M (descending), the left ones M v / |M v|, the third ones
// completed by cross products. False when M v vanishes for either.
inline bool rank2_frame(const Vec9& M, Mat3& U, Mat3& Vt, double sv[2]) {
    double MtM[9];
    ata3(M.data(), MtM);
    double ev[3], V[9];
    jacobi<3>(MtM, ev, V);
    const double va[3] = {V[2], V[5], V[8]}, vb[3] = {V[1], V[4], V[7]};
    double ua[3], ub[3];
    auto apply = [&M](const double* v, double* u, double& n) {
        for (int a = 0; a < 3; ++a) u[a] = M[3 * a] * v[0] + M[3 * a + 1] * v[1] + M[3 * a + 2] * v[2];
        n = std::sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
        if (!(n > 0)) return false;
        for (int a = 0; a < 3; ++a) u[a] /= n;
        return true;
    };
    if (!apply(va, ua, sv[0]) || !apply(vb, ub, sv[1])) return false;
    double uc[3], vc[3];
    cross3(ua, ub, uc);
    cross3(va, vb, vc);
    U = Mat3{{ua[0], ub[0], uc[0], ua[1], ub[1], uc[1], ua[2], ub[2], uc[2]}};
    Vt = Mat3{{va[0], va[1], va[2], vb[0], vb[1], vb[2], vc[0], vc[1], vc[2]}};
    return true;
}

// Solve the D x D system A x = b (Gaussian elimination, partial pivoting).
template <int D>
inline bool solve_dense(double A[D][D], double* b, double* x) {
    for (int c = 0; c < D; ++c) {
        int p = c;
        for (int r = c + 1; r < D; ++r)
            if (std::fabs(A[r][c]) > std::fabs(A[p][c])) p = r;
        if (!(std::fabs(A[p][c]) > 0)) return false;
        if (p != c) {
            for (int k = 0; k < D; ++k) std::swap(A[c][k], A[p][k]);
            std::swap(b[c], b[p]);
        }
        for (int r = c + 1; r < D; ++r) {
            const double f = A[r][c] / A[c][c];
            for (int k = c; k < D; ++k) A[r][k] -= f * A[c][k];
            b[r] -= f * b[c];
        }
    }
    for (int r = D - 1; r >= 0; --r) {
        double s = b[r];
        for (int k = r + 1; k < D; ++k) s -= A[r][k] * x[k];
        x[r] = s / A[r][r];
        if (!std::isfinite(x[r])) return false;
    }
    return true;
}

// `_sampson_lm.LEVERAGE_WIDTHS`.
constexpr double kLeverageWidths = 1.0;

// `_sampson_lm.polish`: `levenberg_marquardt` at Tukey width c on the
// points `keep` (at most `iterations` steps, until one gains less than `tol`
// of the cost), then (`pulled`) again without the matches whose deleted
// residual r / (1 - h), h = w J H^-1 J^T, exceeds c. `keep` loses them.
template <int D, class State>
State polish(State state, Cols& keep, double c, int iterations, double tol) {
    auto cost = [c](const std::vector<double>& res) {
        double f = 0;
        for (double e : res) {
            const double q = std::fabs(e) < c ? 1.0 - (e / c) * (e / c) : 0.0;
            f += 1.0 - q * q * q;
        }
        return f;
    };
    std::vector<double> res, res_new, w, J;
    auto weigh = [&]() {  // Tukey's weights of res; how many are not zero
        w.resize(res.size());
        int nz = 0;
        for (size_t i = 0; i < res.size(); ++i) {
            const double q = 1.0 - (res[i] / c) * (res[i] / c);
            w[i] = std::fabs(res[i]) < c ? q * q : 0.0;
            nz += w[i] != 0.0;
        }
        return nz;
    };
    const double eps = 1e-7;
    // `_sampson_lm.jacobian`: the chain rule through the 3x3 matrix, the
    // analytic gradient of each distance (`sampson_gradient`) times forward
    // differences of the matrix.
    auto jacobian = [&]() {
        state.prepare();
        const Vec9 M0 = state.matrix();
        double dM[D][9];
        for (int j = 0; j < D; ++j) {
            const Vec9 S = state.perturbed(j, eps);
            for (int q = 0; q < 9; ++q) dM[j][q] = (S[q] - M0[q]) * (1.0 / eps);
        }
        J.resize(D * keep.size());
        const double* f = M0.data();
        for (size_t i = 0; i < keep.size(); ++i) {
            const double h1[3] = {keep.x[i], keep.y[i], 1.0}, h2[3] = {keep.u[i], keep.v[i], 1.0};
            const double l0 = f[0] * h1[0] + f[1] * h1[1] + f[2];
            const double l1 = f[3] * h1[0] + f[4] * h1[1] + f[5];
            const double l2 = f[6] * h1[0] + f[7] * h1[1] + f[8];
            const double m0 = f[0] * h2[0] + f[3] * h2[1] + f[6];
            const double m1 = f[1] * h2[0] + f[4] * h2[1] + f[7];
            const double e = h2[0] * l0 + h2[1] * l1 + l2;
            const double s = 1.0 / std::sqrt(l0 * l0 + l1 * l1 + m0 * m0 + m1 * m1);
            const double k = e * s * s * s;  // e / D^(3/2)
            double g[9];
            for (int a = 0; a < 3; ++a)
                for (int b = 0; b < 3; ++b) g[3 * a + b] = h2[a] * h1[b] * s;
            for (int b = 0; b < 3; ++b) {
                g[b] -= k * l0 * h1[b];
                g[3 + b] -= k * l1 * h1[b];
            }
            for (int a = 0; a < 3; ++a) {
                g[3 * a] -= k * h2[a] * m0;
                g[3 * a + 1] -= k * h2[a] * m1;
            }
            for (int j = 0; j < D; ++j) {
                double sum = 0;
                for (int q = 0; q < 9; ++q) sum += g[q] * dM[j][q];
                J[D * i + j] = sum;
            }
        }
    };
    auto gauss_newton = [&](double H[D][D], double* g) {  // Jᵀ W J and Jᵀ W r
        for (int a = 0; a < D; ++a) {
            g[a] = 0;
            for (int b = 0; b < D; ++b) H[a][b] = 0;
        }
        for (size_t i = 0; i < keep.size(); ++i) {
            if (w[i] == 0.0) continue;
            const double* Ji = &J[D * i];
            // inf residuals give non-finite rows; their weight is 0.
            for (int a = 0; a < D; ++a) {
                const double wa = w[i] * Ji[a];
                g[a] += wa * res[i];
                for (int b = a; b < D; ++b) H[a][b] += wa * Ji[b];
            }
        }
        for (int a = 0; a < D; ++a)
            for (int b = 0; b < a; ++b) H[a][b] = H[b][a];
    };
    auto levenberg_marquardt = [&]() {
        residuals(state.matrix().data(), keep, res);
        double f0 = cost(res);
        double lam = 1e-3;
        for (int it = 0; it < iterations; ++it) {
            if (weigh() < 8) break;
            jacobian();
            double H[D][D], g[D];
            gauss_newton(H, g);
            bool improved = false;
            double rel = 0.0;
            for (int inner = 0; inner < 4; ++inner) {
                double A[D][D], rhs[D], step[D];
                for (int a = 0; a < D; ++a) {
                    for (int b = 0; b < D; ++b) A[a][b] = H[a][b];
                    A[a][a] += lam * (H[a][a] + 1e-12);
                    rhs[a] = -g[a];
                }
                if (!solve_dense<D>(A, rhs, step)) break;
                const State next = state.retracted(step);
                residuals(next.matrix().data(), keep, res_new);
                const double f_new = cost(res_new);
                if (std::isfinite(f_new) && f_new < f0) {
                    state = next;
                    res.swap(res_new);
                    rel = (f0 - f_new) / std::max(f0, 1e-300);
                    f0 = f_new;
                    lam = std::max(lam * 0.3, 1e-9);
                    improved = true;
                    break;
                }
                lam *= 10.0;
            }
            if (!improved || rel < tol) break;
        }
    };
    levenberg_marquardt();
    if (weigh() >= 8) {
        jacobian();
        double H[D][D], g[D], Hinv[D][D];
        gauss_newton(H, g);
        bool invertible = true;
        for (int col = 0; col < D && invertible; ++col) {
            double A[D][D], e[D] = {}, x[D];
            for (int a = 0; a < D; ++a)
                for (int b = 0; b < D; ++b) A[a][b] = H[a][b];
            e[col] = 1.0;
            invertible = solve_dense<D>(A, e, x);
            for (int a = 0; a < D; ++a) Hinv[a][col] = x[a];
        }
        if (invertible) {
            std::vector<char> ok(keep.size(), 1);
            bool pulled = false;
            for (size_t i = 0; i < keep.size(); ++i) {
                if (w[i] == 0.0) continue;
                const double* Ji = &J[D * i];
                double h = 0;
                for (int a = 0; a < D; ++a)
                    for (int b = 0; b < D; ++b) h += Ji[a] * Hinv[a][b] * Ji[b];
                h *= w[i];
                const double deleted = h < 1.0 ? std::fabs(res[i]) / (1.0 - h) : kInf;
                if (deleted > kLeverageWidths * c) {
                    ok[i] = 0;
                    pulled = true;
                }
            }
            if (pulled) {
                keep.keep_if(ok);
                levenberg_marquardt();
            }
        }
    }
    return state;
}

}  // namespace sampson_lm
