// The essential matrix for the compiled loop: the five-point solver (the
// constraints of Stewénius' formulation, solved by Nistér's tenth-degree
// polynomial), the 8-point refit projected to two equal singular values, and
// the final five-point search and Levenberg-Marquardt polish on the manifold.
//
// Included by lean.cpp inside its per-instruction-set core (no include
// guard on purpose: it is compiled once per ISA namespace), after FModel,
// whose Sampson residuals E shares. The five-point solver:
//
// 1. the 4-D null space E = x X + y Y + z Z + W of the 5 x 9 epipolar system
//    (Householder QR of its transpose, as numpy's complete QR);
// 2. the ten cubic constraints (det E and 2 E Eᵀ E - tr(E Eᵀ) E) as a
//    10 x 20 matrix over the monomials of degree <= 3;
// 3. Nistér's elimination: the real roots z of a tenth-degree polynomial
//    (Sturm isolation, Newton refinement), (x, y) from a 3 x 3 null vector,
//    a Gauss-Newton step on the constraints where a root is imprecise.
//
// numpy's five_point (models/essential.py) solves the same constraints by
// the eigenvalues of the 10 x 10 action matrix of x (LAPACK's dgeev, batched
// over samples): the same solutions (the tests compare the solution sets);
// on near-degenerate samples (small motions, near-double roots) about one
// sample in 200 differs by a root the tenth-degree polynomial loses or
// splits, which a consensus loop does not notice.

namespace five {

// Monomials of degree <= 3 in (x, y, z): the ten cubic ones, then the
// quotient basis [x², xy, y², xz, yz, z², x, y, z, 1] (essential.py's order).
constexpr int kMono[20][3] = {
    {3, 0, 0}, {2, 1, 0}, {1, 2, 0}, {0, 3, 0}, {2, 0, 1}, {1, 1, 1}, {0, 2, 1},
    {1, 0, 2}, {0, 1, 2}, {0, 0, 3}, {2, 0, 0}, {1, 1, 0}, {0, 2, 0}, {1, 0, 1},
    {0, 1, 1}, {0, 0, 2}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {0, 0, 0}};
constexpr int kLin[4][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {0, 0, 0}};

struct Tables {
    int lin_lin[4][4];    // linear x linear -> quadratic (index in the basis, 0..9)
    int quad_lin[10][4];  // quadratic x linear -> degree <= 3 (index in kMono, 0..19)
    static constexpr int find(int a, int b, int c) {
        for (int i = 0; i < 20; ++i)
            if (kMono[i][0] == a && kMono[i][1] == b && kMono[i][2] == c) return i;
        return -1;
    }
    // constexpr: the products below unroll over constant indices.
    constexpr Tables() : lin_lin(), quad_lin() {
        for (int p = 0; p < 4; ++p)
            for (int q = 0; q < 4; ++q)
                lin_lin[p][q] = find(kLin[p][0] + kLin[q][0], kLin[p][1] + kLin[q][1],
                                     kLin[p][2] + kLin[q][2]) -
                                10;
        for (int p = 0; p < 10; ++p)
            for (int q = 0; q < 4; ++q)
                quad_lin[p][q] = find(kMono[10 + p][0] + kLin[q][0], kMono[10 + p][1] + kLin[q][1],
                                      kMono[10 + p][2] + kLin[q][2]);
    }
};

constexpr Tables kTables{};

inline const Tables& tables() { return kTables; }

using Lin = std::array<double, 4>;
using Quad = std::array<double, 10>;
using Cub = std::array<double, 20>;

inline void lin_mul_add(const Lin& a, const Lin& b, double s, Quad& out) {
    for (int p = 0; p < 4; ++p)
        for (int q = 0; q < 4; ++q) out[kTables.lin_lin[p][q]] += s * a[p] * b[q];
}

inline void quad_lin_mul_add(const Quad& a, const Lin& b, double s, Cub& out) {
    for (int p = 0; p < 10; ++p)
        for (int q = 0; q < 4; ++q) out[kTables.quad_lin[p][q]] += s * a[p] * b[q];
}

// The last four columns of the complete QR of the 9 x 5 matrix Qt (column
// major: Qt[c * 9 + r]): the null space of the 5 x 9 epipolar system. False
// when the 5th diagonal entry of R is below 1e-9 of the largest.
inline bool null_space(double* Qt, double basis[4][9]) {
    double vs[5][9], beta[5];
    double dmax = 0, dmin = kInf;
    for (int c = 0; c < 5; ++c) {
        double* col = Qt + 9 * c;
        double nrm = 0;
        for (int r = c; r < 9; ++r) nrm += col[r] * col[r];
        nrm = std::sqrt(nrm);
        const double alpha = col[c] > 0 ? -nrm : nrm;
        double* v = vs[c];
        for (int r = 0; r < 9; ++r) v[r] = r < c ? 0.0 : col[r];
        v[c] -= alpha;
        double vn = 0;
        for (int r = c; r < 9; ++r) vn += v[r] * v[r];
        beta[c] = vn > 0 ? 2.0 / vn : 0.0;
        for (int c2 = c; c2 < 5; ++c2) {  // apply the reflector to the remaining columns
            double* col2 = Qt + 9 * c2;
            double d = 0;
            for (int r = c; r < 9; ++r) d += v[r] * col2[r];
            d *= beta[c];
            for (int r = c; r < 9; ++r) col2[r] -= d * v[r];
        }
        const double diag = std::fabs(col[c]);
        if (!std::isfinite(diag)) return false;
        dmax = std::max(dmax, diag);
        dmin = std::min(dmin, diag);
    }
    if (!(dmin > 1e-9 * dmax)) return false;
    for (int j = 0; j < 4; ++j) {  // Q e_{5+j} = H0 H1 ... H4 e_{5+j}
        double* b = basis[j];
        for (int r = 0; r < 9; ++r) b[r] = r == 5 + j ? 1.0 : 0.0;
        for (int c = 4; c >= 0; --c) {
            double d = 0;
            for (int r = c; r < 9; ++r) d += vs[c][r] * b[r];
            d *= beta[c];
            for (int r = c; r < 9; ++r) b[r] -= d * vs[c][r];
        }
    }
    return true;
}

// The 10 x 20 constraint matrix of E = x X + y Y + z Z + W (essential.py's
// `_constraint_matrix`): det E, then the nine entries of 2 E Eᵀ E - tr(E Eᵀ) E.
inline void constraints(const double basis[4][9], double A[10][20], const int* col = nullptr) {
    Lin E[3][3];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            for (int p = 0; p < 4; ++p) E[i][j][p] = basis[p][3 * i + j];
    Quad EEt[3][3];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            EEt[i][j].fill(0.0);
            for (int k = 0; k < 3; ++k) lin_mul_add(E[i][k], E[j][k], 1.0, EEt[i][j]);
        }
    Quad tr;
    for (int p = 0; p < 10; ++p) tr[p] = EEt[0][0][p] + EEt[1][1][p] + EEt[2][2][p];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            Cub c{};
            for (int k = 0; k < 3; ++k) quad_lin_mul_add(EEt[i][k], E[k][j], 2.0, c);
            quad_lin_mul_add(tr, E[i][j], -1.0, c);
            for (int e = 0; e < 20; ++e) A[1 + 3 * i + j][col ? col[e] : e] = c[e];
        }
    // det E = row0 · (row1 x row2)
    Quad cof[3];
    for (auto& q : cof) q.fill(0.0);
    lin_mul_add(E[1][1], E[2][2], 1.0, cof[0]);
    lin_mul_add(E[1][2], E[2][1], -1.0, cof[0]);
    lin_mul_add(E[1][2], E[2][0], 1.0, cof[1]);
    lin_mul_add(E[1][0], E[2][2], -1.0, cof[1]);
    lin_mul_add(E[1][0], E[2][1], 1.0, cof[2]);
    lin_mul_add(E[1][1], E[2][0], -1.0, cof[2]);
    Cub det{};
    for (int j = 0; j < 3; ++j) quad_lin_mul_add(cof[j], E[0][j], 1.0, det);
    for (int e = 0; e < 20; ++e) A[0][col ? col[e] : e] = det[e];
}

// Rows 4-9 of B in [I | B] row-equivalent to A (the only rows Nistér's step
// reads): Gaussian elimination with partial pivoting on the leading 10 x 10
// block, then back substitution for those rows only (about half the work of
// the full Gauss-Jordan of `eliminate`). Rows 0-3 of B are left unset.
inline bool eliminate_lower(double A[10][20], double B[10][10]) {
    for (int c = 0; c < 10; ++c) {
        int piv = c;
        for (int r = c + 1; r < 10; ++r)
            if (std::fabs(A[r][c]) > std::fabs(A[piv][c])) piv = r;
        if (!(std::fabs(A[piv][c]) > 0)) return false;
        if (piv != c)
            for (int e = c; e < 20; ++e) std::swap(A[c][e], A[piv][e]);
        const double inv = 1.0 / A[c][c];
        for (int r = c + 1; r < 10; ++r) {
            const double f = A[r][c] * inv;
            if (f == 0) continue;
            for (int e = c + 1; e < 20; ++e) A[r][e] -= f * A[c][e];
        }
    }
    for (int r = 9; r >= 4; --r) {
        const double inv = 1.0 / A[r][r];
        for (int e = 0; e < 10; ++e) {
            double v = A[r][10 + e];
            for (int k = r + 1; k < 10; ++k) v -= A[r][k] * B[k][e];
            B[r][e] = v * inv;
            if (!std::isfinite(B[r][e])) return false;
        }
    }
    return true;
}

// ---------------------------------------------- Nistér's tenth-degree step
// The same solutions as the action matrix's eigenvalues, from a univariate
// polynomial (Nistér, "An efficient solution to the five-point relative pose
// problem", PAMI 2004; PoseLib's `relpose_5pt` is organized the same way):
// Gauss-Jordan on the ten constraints with the monomials in Nistér's order
// leaves three pairs of rows whose combination (row - z * next row) is linear
// in (x, y, 1) with coefficients polynomial in z (degrees 3, 3, 4); their
// 3 x 3 determinant is of degree 10 in z, its real roots are isolated by a
// Sturm sequence and refined by safeguarded Newton steps, and (x, y) is the
// null vector of the 3 x 3 matrix at each root. A Hessenberg QR of the 10 x
// 10 action matrix costs several times as much.

// Nistér's monomial order: the ten eliminated ones
// [x³, y³, x²y, xy², x²z, x², y²z, y², xyz, xy], then
// [xz², xz, x, yz², yz, y, z³, z², z, 1].
constexpr int kNisterMono[20][3] = {
    {3, 0, 0}, {0, 3, 0}, {2, 1, 0}, {1, 2, 0}, {2, 0, 1}, {2, 0, 0}, {0, 2, 1},
    {0, 2, 0}, {1, 1, 1}, {1, 1, 0}, {1, 0, 2}, {1, 0, 1}, {1, 0, 0}, {0, 1, 2},
    {0, 1, 1}, {0, 1, 0}, {0, 0, 3}, {0, 0, 2}, {0, 0, 1}, {0, 0, 0}};

struct NisterPerm {
    int col[20];  // Nistér's column of each kMono monomial (for `constraints`)
    constexpr NisterPerm() : col() {
        for (int i = 0; i < 20; ++i) col[i] = -1;
        for (int i = 0; i < 20; ++i) {
            const int k = Tables::find(kNisterMono[i][0], kNisterMono[i][1], kNisterMono[i][2]);
            if (k >= 0) col[k] = i;
        }
    }
};
constexpr NisterPerm kNisterPerm{};
static_assert([] {
    for (int c : kNisterPerm.col)
        if (c < 0) return false;
    return true;
}());

// Polynomials in z, ascending coefficients.
template <int A, int B>
inline void poly_mul(const double* a, const double* b, double* out) {  // degrees A, B
    for (int k = 0; k <= A + B; ++k) out[k] = 0.0;
    for (int i = 0; i <= A; ++i)
        for (int j = 0; j <= B; ++j) out[i + j] += a[i] * b[j];
}

inline double poly_eval(const double* c, int deg, double x) {
    double s = c[deg];
    for (int k = deg - 1; k >= 0; --k) s = s * x + c[k];
    return s;
}

// A Sturm sequence of a polynomial of degree <= 10 (monic after trimming):
// p0 = p, p1 = p', p_{k+1} = -rem(p_{k-1}, p_k), until a constant.
struct Sturm {
    double c[11][11];
    int deg[11];
    int len = 0;
    bool build(const double* p, int d) {
        for (int k = 0; k <= d; ++k) c[0][k] = p[k];
        deg[0] = d;
        for (int k = 0; k < d; ++k) c[1][k] = (k + 1) * p[k + 1];
        deg[1] = d - 1;
        len = 2;
        while (deg[len - 1] > 0) {
            const double* a = c[len - 2];
            const double* b = c[len - 1];
            const int da = deg[len - 2], db = deg[len - 1];
            double r[11];
            for (int k = 0; k <= da; ++k) r[k] = a[k];
            for (int k = da - db; k >= 0; --k) {  // long division by b
                const double q = r[k + db] / b[db];
                for (int j = 0; j <= db; ++j) r[k + j] -= q * b[j];
            }
            // The remainder has degree < db; drop leading entries at the
            // rounding level of the dividend (exact cancellation in theory).
            double scale = 0;
            for (int k = 0; k <= da; ++k) scale = std::max(scale, std::fabs(a[k]));
            int dr = db - 1;
            while (dr >= 0 && !(std::fabs(r[dr]) > 1e-13 * scale)) --dr;
            if (dr < 0) break;  // a multiple root: the last term is the gcd
            for (int k = 0; k <= dr; ++k) c[len][k] = -r[k];
            deg[len] = dr;
            ++len;
        }
        return true;
    }
    // Sign changes of the sequence at x.
    int changes(double x) const {
        int n = 0;
        double prev = 0;
        for (int s = 0; s < len; ++s) {
            const double v = poly_eval(c[s], deg[s], x);
            if (v == 0) continue;
            if (prev != 0 && (v < 0) != (prev < 0)) ++n;
            prev = v;
        }
        return n;
    }
};

// The root of p in (lo, hi], where p changes sign once: Newton steps kept
// inside the bracket, bisection otherwise.
inline double refine_root(const double* p, int d, double lo, double hi) {
    double flo = poly_eval(p, d, lo);
    double x = 0.5 * (lo + hi);
    // Stop at 1e-12 relative steps: the polynomial's own rounding noise keeps
    // Newton from settling at machine precision, and polish_root restores
    // the digits the solution needs.
    for (int it = 0; it < 100; ++it) {  // bisection from a 2^60-wide bracket fits
        double f = p[d], df = 0;
        for (int k = d - 1; k >= 0; --k) {
            df = df * x + f;
            f = f * x + p[k];
        }
        if (f == 0) return x;
        if ((f < 0) == (flo < 0)) {
            lo = x;
            flo = f;
        } else {
            hi = x;
        }
        double xn = df != 0 ? x - f / df : 0.5 * (lo + hi);
        if (!(xn > lo && xn < hi)) xn = 0.5 * (lo + hi);
        if (std::fabs(xn - x) <= 1e-12 * std::max(1.0, std::fabs(x))) return xn;
        x = xn;
    }
    return x;
}

// The real roots of the degree-d polynomial p (d <= 10), ascending: Sturm
// isolation by bisection from the Fujiwara bound, then refine_root.
inline int real_roots(const double* p_in, int d, double* roots) {
    double p[11];
    double scale = 0;
    for (int k = 0; k <= d; ++k) scale = std::max(scale, std::fabs(p_in[k]));
    if (!(scale > 0) || !std::isfinite(scale)) return 0;
    while (d > 0 && !(std::fabs(p_in[d]) > 1e-14 * scale)) --d;  // trim a vanishing lead
    if (d < 1) return 0;
    for (int k = 0; k <= d; ++k) p[k] = p_in[k] / p_in[d];
    double bound = 0;  // Fujiwara: every root below 2 max |a_{d-k}|^{1/k} (the last halved)
    for (int k = 1; k <= d; ++k) {
        const double a = std::fabs(p[d - k]) * (k == d ? 0.5 : 1.0);
        if (a > 0) bound = std::max(bound, std::pow(a, 1.0 / k));
    }
    bound = 2.0 * bound + 1e-12;
    Sturm S;
    S.build(p, d);
    struct Interval {
        double lo, hi;
        int clo, chi, depth;
    };
    Interval stack[64];
    int top = 0, n = 0;
    stack[top++] = {-bound, bound, S.changes(-bound), S.changes(bound), 0};
    while (top > 0) {
        const Interval I = stack[--top];
        const int count = I.clo - I.chi;
        if (count <= 0) continue;
        const double flo = poly_eval(p, d, I.lo), fhi = poly_eval(p, d, I.hi);
        if (count == 1 && (flo < 0) != (fhi < 0)) {
            roots[n++] = refine_root(p, d, I.lo, I.hi);
            continue;
        }
        const double mid = 0.5 * (I.lo + I.hi);
        if (I.depth >= 60 || !(mid > I.lo && mid < I.hi)) {
            // A cluster below the resolution (a double root): one root.
            if (n < 10) roots[n++] = mid;
            continue;
        }
        if (top + 2 > 64) continue;
        const int cm = S.changes(mid);
        // Upper half first so that the roots come out ascending.
        stack[top++] = {mid, I.hi, cm, I.chi, I.depth + 1};
        stack[top++] = {I.lo, mid, I.clo, cm, I.depth + 1};
        if (n >= 10) break;
    }
    return n;
}

// Solutions whose trace residual exceeds this get Gauss-Newton steps.
constexpr double kPolishTol = 1e-10;

// || 2 E Eᵀ E - tr(E Eᵀ) E || of a unit-norm E: zero on the essential
// manifold (the nine trace constraints).
inline double trace_residual(const Vec9& E) {
    double EEt[9];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            EEt[3 * i + j] = E[3 * i] * E[3 * j] + E[3 * i + 1] * E[3 * j + 1] + E[3 * i + 2] * E[3 * j + 2];
    const double tr = EEt[0] + EEt[4] + EEt[8];
    double s = 0;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            const double v = 2.0 * (EEt[3 * i] * E[j] + EEt[3 * i + 1] * E[3 + j] + EEt[3 * i + 2] * E[6 + j]) -
                             tr * E[3 * i + j];
            s += v * v;
        }
    return std::sqrt(s);
}

// Gauss-Newton steps on the ten cubic constraints A m(x, y, z) = 0 (A in
// Nistér's order): the tenth-degree polynomial is worse conditioned than the
// action matrix (its roots lose digits on near-degenerate samples), and
// a few steps from its root recover the eigenvalue solver's precision.
inline void polish_root(const double A[10][20], double* xyz) {
    for (int it = 0; it < 3; ++it) {
        const double x = xyz[0], y = xyz[1], z = xyz[2];
        double m[20], dm[3][20];
        for (int k = 0; k < 20; ++k) {
            const int a = kNisterMono[k][0], b = kNisterMono[k][1], c = kNisterMono[k][2];
            const double px[4] = {1, x, x * x, x * x * x}, py[4] = {1, y, y * y, y * y * y},
                         pz[4] = {1, z, z * z, z * z * z};
            m[k] = px[a] * py[b] * pz[c];
            dm[0][k] = a ? a * px[a - 1] * py[b] * pz[c] : 0.0;
            dm[1][k] = b ? b * px[a] * py[b - 1] * pz[c] : 0.0;
            dm[2][k] = c ? c * px[a] * py[b] * pz[c - 1] : 0.0;
        }
        double r[10], J[10][3];
        for (int i = 0; i < 10; ++i) {
            r[i] = 0;
            J[i][0] = J[i][1] = J[i][2] = 0;
            for (int k = 0; k < 20; ++k) {
                r[i] += A[i][k] * m[k];
                for (int v = 0; v < 3; ++v) J[i][v] += A[i][k] * dm[v][k];
            }
        }
        double H[3][3] = {{0}}, g[3] = {0};
        for (int i = 0; i < 10; ++i)
            for (int a = 0; a < 3; ++a) {
                g[a] += J[i][a] * r[i];
                for (int b = 0; b < 3; ++b) H[a][b] += J[i][a] * J[i][b];
            }
        // Cramer's rule on the 3 x 3 normal equations.
        const double det = H[0][0] * (H[1][1] * H[2][2] - H[1][2] * H[2][1]) -
                           H[0][1] * (H[1][0] * H[2][2] - H[1][2] * H[2][0]) +
                           H[0][2] * (H[1][0] * H[2][1] - H[1][1] * H[2][0]);
        if (!(std::fabs(det) > 0) || !std::isfinite(det)) return;
        double step[3];
        for (int v = 0; v < 3; ++v) {
            double Hc[3][3];
            for (int a = 0; a < 3; ++a)
                for (int b = 0; b < 3; ++b) Hc[a][b] = b == v ? g[a] : H[a][b];
            step[v] = (Hc[0][0] * (Hc[1][1] * Hc[2][2] - Hc[1][2] * Hc[2][1]) -
                       Hc[0][1] * (Hc[1][0] * Hc[2][2] - Hc[1][2] * Hc[2][0]) +
                       Hc[0][2] * (Hc[1][0] * Hc[2][1] - Hc[1][1] * Hc[2][0])) /
                      det;
        }
        for (int v = 0; v < 3; ++v) xyz[v] -= step[v];
        if (std::fabs(step[0]) + std::fabs(step[1]) + std::fabs(step[2]) <=
            1e-14 * (1.0 + std::fabs(xyz[0]) + std::fabs(xyz[1]) + std::fabs(xyz[2])))
            return;
    }
}

// The five-point essential matrices of one sample by Nistér's polynomial.
inline int solve_nister(const double basis[4][9], Vec9* out) {
    double A0[10][20], A[10][20], B[10][10];
    constraints(basis, A0, kNisterPerm.col);
    std::memcpy(A, A0, sizeof(A));  // A0 stays for polish_root
    if (!eliminate_lower(A, B)) return 0;
    // Row 2i+4 - z * row 2i+5 (the x²z / x², y²z / y², xyz / xy pairs): the
    // coefficients of x, y and 1 as polynomials in z (ascending).
    double P[3][3][5];
    for (int i = 0; i < 3; ++i) {
        const double* e = B[4 + 2 * i];
        const double* f = B[5 + 2 * i];
        for (int v = 0; v < 2; ++v) {  // x: columns 0-2, y: 3-5 (z², z, 1)
            const int o = 3 * v;
            P[i][v][0] = e[o + 2];
            P[i][v][1] = e[o + 1] - f[o + 2];
            P[i][v][2] = e[o] - f[o + 1];
            P[i][v][3] = -f[o];
            P[i][v][4] = 0.0;
        }
        P[i][2][0] = e[9];  // 1: columns 6-9 (z³, z², z, 1)
        P[i][2][1] = e[8] - f[9];
        P[i][2][2] = e[7] - f[8];
        P[i][2][3] = e[6] - f[7];
        P[i][2][4] = -f[6];
    }
    // det = P00 (P11 P22 - P12 P21) - P01 (P10 P22 - P12 P20) + P02 (P10 P21 - P11 P20)
    double t1[8], t2[8], t3[7], t4[7], m0[8], m1[8], m2[7], d0[11], d1[11], d2[11], det[11];
    poly_mul<3, 4>(P[1][1], P[2][2], t1);
    poly_mul<4, 3>(P[1][2], P[2][1], t2);
    for (int k = 0; k < 8; ++k) m0[k] = t1[k] - t2[k];
    poly_mul<3, 4>(P[1][0], P[2][2], t1);
    poly_mul<4, 3>(P[1][2], P[2][0], t2);
    for (int k = 0; k < 8; ++k) m1[k] = t1[k] - t2[k];
    poly_mul<3, 3>(P[1][0], P[2][1], t3);
    poly_mul<3, 3>(P[1][1], P[2][0], t4);
    for (int k = 0; k < 7; ++k) m2[k] = t3[k] - t4[k];
    poly_mul<3, 7>(P[0][0], m0, d0);
    poly_mul<3, 7>(P[0][1], m1, d1);
    poly_mul<4, 6>(P[0][2], m2, d2);
    for (int k = 0; k < 11; ++k) det[k] = d0[k] - d1[k] + d2[k];
    double zs[10];
    const int nz = real_roots(det, 10, zs);
    int n_out = 0;
    for (int r = 0; r < nz; ++r) {
        const double z = zs[r];
        double M[3][3];
        for (int i = 0; i < 3; ++i)
            for (int v = 0; v < 3; ++v) M[i][v] = poly_eval(P[i][v], v == 2 ? 4 : 3, z);
        // (x, y, 1) spans the null space: the largest cross product of two rows.
        double best[3] = {0, 0, 0}, bn = -1;
        for (int a = 0; a < 3; ++a) {
            const double* p = M[a];
            const double* q = M[(a + 1) % 3];
            const double c[3] = {p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2],
                                 p[0] * q[1] - p[1] * q[0]};
            const double cn = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
            if (cn > bn) {
                bn = cn;
                std::copy(c, c + 3, best);
            }
        }
        if (!(std::fabs(best[2]) > 1e-12 * std::sqrt(bn))) continue;  // a solution at infinity
        double cf[4] = {best[0] / best[2], best[1] / best[2], z, 1.0};
        Vec9& E = out[n_out];
        auto compose = [&]() {
            double nrm = 0;
            for (int e = 0; e < 9; ++e) {
                E[e] = cf[0] * basis[0][e] + cf[1] * basis[1][e] + cf[2] * basis[2][e] + cf[3] * basis[3][e];
                nrm += E[e] * E[e];
            }
            nrm = std::sqrt(nrm);
            if (!(nrm > 0) || !std::isfinite(nrm)) return false;
            for (double& e : E) e /= nrm;
            return true;
        };
        if (!compose()) continue;
        if (!(trace_residual(E) <= kPolishTol)) {  // rare: only imprecise roots pay for it
            const Vec9 E0 = E;
            const double q0 = trace_residual(E0);
            polish_root(A0, cf);
            if (!compose() || !(trace_residual(E) < q0)) E = E0;
        }
        ++n_out;
    }
    return n_out;
}

// The five-point essential matrices of one sample: x1, y1, x2, y2 of the five
// points; unit Frobenius norm, up to 10. Returns how many.
inline int solve(const double* x1, const double* y1, const double* x2, const double* y2, Vec9* out) {
    double Qt[45];  // 9 x 5, column major: column k is the row kron(x2_k, x1_k)
    for (int k = 0; k < 5; ++k) {
        const double a[3] = {x1[k], y1[k], 1.0}, b[3] = {x2[k], y2[k], 1.0};
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) Qt[9 * k + 3 * i + j] = b[i] * a[j];
    }
    double basis[4][9];
    if (!null_space(Qt, basis)) return 0;
return solve_nister(basis, out);
}

}  // namespace five

// The nearest essential matrix to F (singular values (1, 1, 0), unit norm:
// Hartley and Zisserman, Result 9.18); false when F is not finite or rank < 2.
inline bool project_essential(Vec9& F) {
    double FtF[9];
    ata3(F.data(), FtF);
    for (double e : FtF)
        if (!std::isfinite(e)) return false;
    double ev[3], V[9];
    jacobi<3>(FtF, ev, V);
    // sv[1] > 1e-12 sv[0] on the singular values, squared here.
    if (!(ev[1] > 1e-24 * ev[2])) return false;
    Vec9 E{};
    for (int i = 1; i < 3; ++i) {
        const double vi[3] = {V[i], V[3 + i], V[6 + i]};
        double u[3], un = 0;
        for (int a = 0; a < 3; ++a) {
            u[a] = F[3 * a] * vi[0] + F[3 * a + 1] * vi[1] + F[3 * a + 2] * vi[2];
            un += u[a] * u[a];
        }
        un = std::sqrt(un);
        if (!(un > 0)) return false;
        for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) E[3 * a + b] += u[a] / un * vi[b];
    }
    const double s = 1.0 / std::sqrt(2.0);
    for (int e = 0; e < 9; ++e) F[e] = E[e] * s;
    return true;
}

// ------------------------------------------------------------------ essential
// Points are normalized camera coordinates and the frame is the identity:
// F's Sampson residuals serve E as they are; the minimal solver and the
// refit differ.
struct EModel : FModel {
    static constexpr int m = 5;
    static constexpr int fit_size = 8;
    static constexpr int solutions = 10;
    // Hypotheses of each round are first scored on this many strided points
    // of the spectral set (`_strided_prefilter`).
    static constexpr int prefilter_points = 128;

    static int minimal(const Pts& P, const int64_t* id, Vec9* out, double) {
        double x1[5], y1[5], x2[5], y2[5];
        for (int k = 0; k < 5; ++k) {
            x1[k] = P.x[id[k]];
            y1[k] = P.y[id[k]];
            x2[k] = P.u[id[k]];
            y2[k] = P.v[id[k]];
        }
        return five::solve(x1, y1, x2, y2, out);
    }

    // `_e_fit`: (weighted) 8-point fit on Hartley-normalized points (the
    // frame must stay the identity for E, so the fit normalizes its own
    // selection), mapped back and projected to the nearest essential matrix.
    static bool fit(const Pts& P, const std::vector<int64_t>& sel, const double* w, Vec9& out) {
        if (sel.size() < 8) return false;
        double sw = 0, sx = 0, sy = 0, su = 0, sv = 0, sxx = 0, suu = 0;
        for (size_t k = 0; k < sel.size(); ++k) {
            const int64_t i = sel[k];
            const double wk = w ? w[k] : 1.0;
            const double x = P.x[i], y = P.y[i], u = P.u[i], v = P.v[i];
            sw += wk;
            sx += wk * x;
            sy += wk * y;
            su += wk * u;
            sv += wk * v;
            sxx += wk * (x * x + y * y);
            suu += wk * (u * u + v * v);
        }
        if (!(sw > 0)) return false;
        const double inv = 1.0 / sw;
        const double m1x = sx * inv, m1y = sy * inv, m2x = su * inv, m2y = sv * inv;
        const double v1 = sxx * inv - m1x * m1x - m1y * m1y;
        const double v2 = suu * inv - m2x * m2x - m2y * m2y;
        const double s1 = std::sqrt(2.0 / std::max(v1, 1e-300));
        const double s2 = std::sqrt(2.0 / std::max(v2, 1e-300));
        // The moments of the rows r = kron(a, b), a = (u, v, 1), b = (x, y, 1):
        // M[3i + j][3k + l] = Σ w a_i a_k b_j b_l, 36 distinct sums of the six
        // products of each image, accumulated over the gathered (normalized)
        // points one a-product at a time so that the passes vectorize.
        const size_t n = sel.size();
        thread_local std::vector<double> buf;
        buf.resize(5 * n);
        double* X = buf.data();
        double* Y = X + n;
        double* U = Y + n;
        double* V = U + n;
        double* Wt = V + n;
        for (size_t k = 0; k < n; ++k) {
            const int64_t i = sel[k];
            X[k] = s1 * (P.x[i] - m1x);
            Y[k] = s1 * (P.y[i] - m1y);
            U[k] = s2 * (P.u[i] - m2x);
            V[k] = s2 * (P.v[i] - m2y);
            Wt[k] = w ? w[k] : 1.0;
        }
        double S[6][6];  // S[a-product][b-product], products (·², ·, 1) ordered (uu, uv, u, vv, v, 1)
        for (int qa = 0; qa < 6; ++qa) {
            double s0 = 0, s1_ = 0, s2_ = 0, s3 = 0, s4 = 0, s5 = 0;
#pragma omp simd reduction(+ : s0, s1_, s2_, s3, s4, s5)
            for (size_t k = 0; k < n; ++k) {
                const double u = U[k], v = V[k];
                const double q = Wt[k] * (qa == 0 ? u * u : qa == 1 ? u * v : qa == 2 ? u : qa == 3 ? v * v : qa == 4 ? v : 1.0);
                const double x = X[k], y = Y[k];
                s0 += q * x * x;
                s1_ += q * x * y;
                s2_ += q * x;
                s3 += q * y * y;
                s4 += q * y;
                s5 += q;
            }
            S[qa][0] = s0;
            S[qa][1] = s1_;
            S[qa][2] = s2_;
            S[qa][3] = s3;
            S[qa][4] = s4;
            S[qa][5] = s5;
        }
        static constexpr int pair[3][3] = {{0, 1, 2}, {1, 3, 4}, {2, 4, 5}};
        double M[81];
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
                for (int k = 0; k < 3; ++k)
                    for (int l = 0; l < 3; ++l) M[(3 * i + j) * 9 + 3 * k + l] = S[pair[i][k]][pair[j][l]];
        Vec9 Fn;
        if (!smallest_eigvec9(M, Fn.data())) return false;
        // F = T2ᵀ F' T1 with T = [[s, 0, -s m_x], [0, s, -s m_y], [0, 0, 1]].
        const double T1[9] = {s1, 0, -s1 * m1x, 0, s1, -s1 * m1y, 0, 0, 1};
        const double T2[9] = {s2, 0, -s2 * m2x, 0, s2, -s2 * m2y, 0, 0, 1};
        double FT[9];
        for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) {
                double s = 0;
                for (int c = 0; c < 3; ++c) s += Fn[3 * a + c] * T1[3 * c + b];
                FT[3 * a + b] = s;
            }
        for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) {
                double s = 0;
                for (int c = 0; c < 3; ++c) s += T2[3 * c + a] * FT[3 * c + b];
                out[3 * a + b] = s;
            }
        return project_essential(out);
    }
};

// ------------------------------------------------- final search and polish
// `local_five_point` and `_wider_polish` of models/essential.py: the loop's
// refits are linear (8-point, projected); on a few dozen noisy matches they
// stop at imprecise models. A last search draws five-point models from the
// winner's widened inliers, polishes the best few by Levenberg-Marquardt on
// Tukey-weighted Sampson distances over E = [t]ₓ R, and polishes the result
// once more at the width of the fitted noise when a Gaussian-plus-uniform
// model of the residuals finds that more likely.
namespace epolish {

using namespace sampson_lm;

inline Vec9 build(const Mat3& R, const double* t) {
    const Mat3 E = mul(skew(t), R);
    Vec9 out;
    std::copy(E.a, E.a + 9, out.begin());
    return out;
}

// `_chirality_mask`: whether match i may be an inlier of the pose E stands
// for (Ra or Rb with t or -t, the one with the most matches in front of
// both cameras): false when it triangulates behind either camera with more
// parallax than `min_sin` (the sine of the angle between its rays).
inline std::vector<char> chirality_mask(const Mat3& Ra, const Mat3& Rb, const double* t,
                                        const Cols& c, double min_sin) {
    const size_t n = c.size();
    std::vector<signed char> side[2];
    int64_t best_count = -1;
    int best_pose = 0;
    const double min_sin2 = min_sin * min_sin;
    for (int k = 0; k < 2; ++k) {
        const Mat3& R = k == 0 ? Ra : Rb;
        side[k].assign(n, 0);
        int64_t plus = 0, minus = 0;
        for (size_t i = 0; i < n; ++i) {
            const double h[3] = {c.x[i], c.y[i], 1.0};
            double a[3];
            for (int r = 0; r < 3; ++r) a[r] = R.a[3 * r] * h[0] + R.a[3 * r + 1] * h[1] + R.a[3 * r + 2] * h[2];
            const double b[3] = {c.u[i], c.v[i], 1.0};
            const double aa = a[0] * a[0] + a[1] * a[1] + a[2] * a[2];
            const double bb = b[0] * b[0] + b[1] * b[1] + 1.0;
            const double ab = a[0] * b[0] + a[1] * b[1] + a[2];
            const double det = aa * bb - ab * ab;
            if (!(det > min_sin2 * aa * bb)) continue;  // too little parallax to judge
            const double at = a[0] * t[0] + a[1] * t[1] + a[2] * t[2];
            const double bt = b[0] * t[0] + b[1] * t[1] + t[2];
            // Depths along both rays: [a, -b] (l1, l2) = -t in least squares.
            const double l1 = (ab * bt - at * bb) / det, l2 = (aa * bt - ab * at) / det;
            if (l1 > 0 && l2 > 0) {
                side[k][i] = 1;
                ++plus;
            } else if (l1 < 0 && l2 < 0) {
                side[k][i] = -1;
                ++minus;
            } else {
                side[k][i] = 2;  // behind one camera whatever the sign of t
            }
        }
        if (plus > best_count) {
            best_count = plus;
            best_pose = 2 * k;
        }
        if (minus > best_count) {
            best_count = minus;
            best_pose = 2 * k + 1;
        }
    }
    const std::vector<signed char>& s = side[best_pose / 2];
    const signed char front = best_pose % 2 == 0 ? 1 : -1;
    std::vector<char> ok(n);
    for (size_t i = 0; i < n; ++i) ok[i] = s[i] == 0 || s[i] == front;
    return ok;
}

// `models.essential._CHIRAL_SIGMAS`.
constexpr double kChiralSigmas = 3.0;
// E = [t]x R as a `sampson_lm` state: a rotation increment (3) and a
// tangent step of the unit t (2) in the basis B of its orthogonal complement.
struct EState {
    Mat3 R;
    double t[3];
    double B[3][2];
    Vec9 matrix() const { return build(R, t); }
    void prepare() {
        const int a = std::fabs(t[0]) < 0.6 ? 0 : (std::fabs(t[1]) < 0.6 ? 1 : 2);
        double e[3] = {0, 0, 0};
        e[a] = 1.0;
        double b1[3], b2[3];
        cross3(t, e, b1);
        const double n1 = std::sqrt(b1[0] * b1[0] + b1[1] * b1[1] + b1[2] * b1[2]);
        for (double& x : b1) x /= n1;
        cross3(t, b1, b2);
        for (int k = 0; k < 3; ++k) {
            B[k][0] = b1[k];
            B[k][1] = b2[k];
        }
    }
    Vec9 perturbed(int j, double eps) const {
        if (j < 3) {
            double dw[3] = {0, 0, 0};
            dw[j] = eps;
            return build(mul(exp_so3(dw), R), t);
        }
        double tj[3];
        for (int k = 0; k < 3; ++k) tj[k] = t[k] + eps * B[k][j - 3];
        const double n = std::sqrt(tj[0] * tj[0] + tj[1] * tj[1] + tj[2] * tj[2]);
        for (double& x : tj) x /= n;
        return build(R, tj);
    }
    EState retracted(const double* step) const {
        EState out = *this;
        out.R = mul(exp_so3(step), R);
        for (int k = 0; k < 3; ++k) out.t[k] = t[k] + B[k][0] * step[3] + B[k][1] * step[4];
        const double n = std::sqrt(out.t[0] * out.t[0] + out.t[1] * out.t[1] + out.t[2] * out.t[2]);
        for (double& x : out.t) x /= n;
        return out;
    }
};

// `_refine_c`: Levenberg-Marquardt on Tukey's biweight (zero at c) of the
// Sampson distances, over a rotation increment and a tangent step of the
// unit t; each step kept only if the robust cost falls. Matches behind a
// camera (`chirality_mask`, parallax above 3 noise scales, c / 4.685 each)
// take no part, nor (after a first polish) the matches E fits only because
// each pulls it there (`_pulled`). Unit norm.
inline Vec9 refine_c(const Vec9& E0, const Pts& P, double c, int iterations) {
    Vec9 E = E0;
    std::vector<double> r;
    residuals(E.data(), P, r);
    Vec9 unitE = E0;
    unit_norm(unitE);
    Mat3 U, Vt;
    double sv[2];
    if (!rank2_frame(E, U, Vt, sv)) return unitE;
    const Mat3 W{{0, 1, 0, -1, 0, 0, 0, 0, 1}};
    Mat3 R = mul(mul(U, W), Vt);
    double t[3] = {U.a[2], U.a[5], U.a[8]};  // U's third column
    {
        const Vec9 Et = build(R, t);
        double d = 0;
        for (int e = 0; e < 9; ++e) d += Et[e] * E[e];
        if (d < 0)
            for (double& x : t) x = -x;
    }
    Cols keep;  // the points that can matter during the polish, in front of the cameras
    for (int64_t i = 0; i < P.n; ++i)
        if (std::fabs(r[i]) <= 2.0 * c) keep.push(P, i);
    const Mat3 Wt{{0, -1, 0, 1, 0, 0, 0, 0, 1}};
    keep.keep_if(chirality_mask(R, mul(mul(U, Wt), Vt), t, keep, kChiralSigmas * c / 4.685));
    EState state{R, {t[0], t[1], t[2]}, {}};
    state = sampson_lm::polish<5>(state, keep, c, iterations, 1e-7);
    Vec9 out = state.matrix();
    if (!unit_norm(out)) return unitE;
    return out;
}

// `refine_essential`: Tukey's width from the inliers' median distance.
inline Vec9 refine(const Vec9& E, const Pts& P, double threshold) {
    std::vector<double> r, a;
    residuals(E.data(), P, r);
    for (double e : r)
        if (std::fabs(e) <= threshold) a.push_back(std::fabs(e));
    if (a.size() < 8) {
        Vec9 out = E;
        unit_norm(out);
        return out;
    }
    // numpy's median: the mean of the two middle values of an even count.
    const size_t k = a.size() / 2;
    std::nth_element(a.begin(), a.begin() + k, a.end());
    double med = a[k];
    if (a.size() % 2 == 0) med = 0.5 * (med + *std::max_element(a.begin(), a.begin() + k));
    const double c = std::min(std::max(4.685 * med / 0.6745, threshold), 3.0 * threshold);
    return refine_c(E, P, c, 10);
}

// Truncated-quadratic consensus (squared width t2w) of the n points X, Y, U, V
// (squared Sampson distances: no square root; branch free, vectorized).
inline double msac(const double* E, const double* X, const double* Y, const double* U,
                   const double* V, int64_t n, double t2w) {
    const double inv = 1.0 / t2w;
    double s = 0;
#pragma omp simd reduction(+ : s)
    for (int64_t i = 0; i < n; ++i) {
        double e, den;
        sampson_terms(E, X[i], Y[i], U[i], V[i], e, den);
        const double q = 1.0 - e * e * inv / den;
        s += den > 0 && q > 0 ? q : 0.0;
    }
    return s;
}

inline double msac(const double* E, const Pts& P, double t2w) {
    return msac(E, P.x.data(), P.y.data(), P.u.data(), P.v.data(), P.n, t2w);
}

inline double msac(const double* E, const Cols& c, double t2w) {
    return msac(E, c.x.data(), c.y.data(), c.u.data(), c.v.data(), static_cast<int64_t>(c.size()), t2w);
}

// `_mixture_fit`: (σ, inlier share) of the residuals within `window` (`mixture_noise`).
inline bool mixture_fit(const std::vector<double>& r, double window, double& sigma, double& share) {
    std::vector<double> r2(r.size());
    for (size_t i = 0; i < r.size(); ++i) r2[i] = r[i] * r[i];
    const double var = (0.25 * window / 5.0) * (0.25 * window / 5.0);
    return mixture_noise(r2, window * window, false, var, 30, sigma, share);
}

inline double mixture_loglik(const std::vector<double>& r, double sigma, double share, double window) {
    double s = 0;
    const double cn = std::sqrt(2.0 / M_PI) / sigma, floor = (1.0 - share) / window;
    for (double e : r) {
        const double a = std::fabs(e);
        s += std::log(a <= window ? share * std::exp(-0.5 * (a / sigma) * (a / sigma)) * cn + floor : floor);
    }
    return s;
}

// `_wider_polish`: a second polish at 4.685 fitted noise scales, kept when
// the mixture (fitted once, at E) finds it more likely.
inline Vec9 wider_polish(const Vec9& E, const Pts& P, double threshold) {
    const double window = 5.0 * threshold;
    std::vector<double> r, ra;
    residuals(E.data(), P, r);
    double sigma, share;
    if (!mixture_fit(r, window, sigma, share)) return E;
    const double c = std::min(std::max(4.685 * sigma, threshold), window);
    const Vec9 alt = refine_c(E, P, c, 10);
    residuals(alt.data(), P, ra);
    return mixture_loglik(ra, sigma, share, window) > mixture_loglik(r, sigma, share, window) ? alt : E;
}

struct SearchConfig {
    int64_t samples = 12, polish = 1, rounds = 3;  // engine_fast._E_SEARCH sets them
    double widen = 2.0, width = 1.5, round_gain = 5e-3;
};

// `local_five_point`: up to `rounds` rounds of `samples` five-point models of
// the points within `widen` thresholds of the best, the `polish` of greatest
// consensus (on at most 256 of those points) polished; then `wider_polish`.
inline Vec9 local_five_point(const Vec9& E0, const Pts& P, double threshold, Rng& rng,
                             const SearchConfig& sc) {
    const double t2w = (threshold * sc.width) * (threshold * sc.width);
    Vec9 best = refine(E0, P, threshold);
    double best_q = msac(best.data(), P, t2w);
    std::vector<double> r;
    std::vector<int64_t> idx;
    std::vector<Vec9> cand;
    Vec9 sols[10];
    for (int64_t round = 0; round < sc.rounds; ++round) {
        residuals(best.data(), P, r);
        idx.clear();
        for (int64_t i = 0; i < P.n; ++i)
            if (std::fabs(r[i]) <= sc.widen * threshold) idx.push_back(i);
        const int64_t n_idx = static_cast<int64_t>(idx.size());
        if (n_idx < 6) break;
        cand.clear();
        int64_t pick[5], gid[5];
        for (int64_t s = 0; s < sc.samples; ++s) {
            distinct(rng, n_idx, 5, pick);
            for (int k = 0; k < 5; ++k) gid[k] = idx[pick[k]];
            const int ns = EModel::minimal(P, gid, sols, 0.0);
            for (int k = 0; k < ns; ++k) cand.push_back(sols[k]);
        }
        if (cand.empty()) break;
        Cols rank;
        const int64_t stride = std::max<int64_t>(1, n_idx / 256);
        for (int64_t k = 0; k < n_idx; k += stride) rank.push(P, idx[k]);
        std::vector<double> q(cand.size());
        for (size_t k = 0; k < cand.size(); ++k) q[k] = msac(cand[k].data(), rank, t2w);
        std::vector<size_t> order(cand.size());
        std::iota(order.begin(), order.end(), 0);
        const size_t top = std::min<size_t>(static_cast<size_t>(sc.polish), order.size());
        std::partial_sort(order.begin(), order.begin() + top, order.end(), [&](size_t a, size_t b) {
            return q[a] > q[b] || (q[a] == q[b] && a < b);
        });
        const double before = best_q;
        for (size_t k = 0; k < top; ++k) {
            const Vec9 polished = refine(cand[order[k]], P, threshold);
            const double pq = msac(polished.data(), P, t2w);
            if (pq > best_q) {
                best = polished;
                best_q = pq;
            }
        }
        // Another round only after a real gain (rounding-level gains would
        // otherwise buy every round).
        if (!(best_q > before * (1.0 + sc.round_gain))) break;
    }
    return wider_polish(best, P, threshold);
}

}  // namespace epolish
