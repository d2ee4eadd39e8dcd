// qpctrl's compiled control step (qpctrl._step): the Python step of qpctrl.control.Controller for
// the built-in terms, in one call.
//
// The Python side (qpctrl/control/compiled.py) lays the QP out (qpctrl.control.assembly.Assembly:
// every array, block and weight) and hands this module the model's joints and the addresses of
// those arrays once; each step then runs here without a Python call:
//
//   kinematics  pinocchio's computeJointJacobians, updateFramePlacements and getFrameJacobian
//               (LOCAL_WORLD_ALIGNED) on the model rebuilt here (revolute joints);
//   terms       the loop closure J_c q̇ = −(gain/dt) e_c (+ the measured drift; 000 eq. 7, 14),
//               the object point (eq. 38-39), point on plane (eq. 35-37) and pose (eq. 30) tasks,
//               hard or soft, the joint-limit criterion Z (§5.2), the posture, damping and
//               link-point tasks, the half-space rows and the singularity barrier's σ_min rows
//               (001 §5.1, LAPACK's dgesdd as numpy calls it), the joint position limits and the
//               velocity bounds as a box;
//   cost        H = Σ w Jᵀ J + (λ + μ) I, f = −Σ w Jᵀ v* (the soft rows, μ the tasks' damping);
//   solve       daqp's dual active set, warm-started with the last active set, on those arrays;
//   step        q̇ clipped to its box, the closure's drift model check, the fast-step check,
//               q + q̇ dt kept within the limits, the drift the step predicts for the next one.
//
// Each operation is the one the Python step does, in the same order and through the same code: the
// pin wheel's pinocchio library, the BLAS functions numpy calls (with numpy's arguments), the daqp
// wheel's solver functions; the two steps then give the same q̇ to the bit (tests/test_compiled.py).
// What the Python step does rarely (a failed solve, the closure's drift model after a jump of q̇,
// the projection of a fast step) is handed back to it: the step's code says where it stopped.

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/spatial/explog.hpp>
#include <Eigen/SVD>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <structmember.h>  // PyMemberDef (a __slots__ field's offset)

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

extern "C" {
#include "api.h"
#include "constants.h"
#include "types.h"
#include "utils.h"
}

namespace py = pybind11;

namespace {

// -- arrays shared with Python ---------------------------------------------------------------------
// A view of a float64 numpy array (C-contiguous, or a 2-D one whose rows are contiguous) kept alive
// by a reference to its owner.
struct View {
    double* data = nullptr;
    py::ssize_t rows = 0, cols = 0, stride = 0;  // stride: between rows, in doubles
    py::object owner;

    double& operator()(py::ssize_t i, py::ssize_t j) const { return data[i * stride + j]; }
    double& operator[](py::ssize_t i) const { return data[i]; }
};

View view(const py::handle& obj, const char* what, int ndim, bool writable = true) {
    Py_buffer buffer;
    const int flags = PyBUF_STRIDES | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj.ptr(), &buffer, flags) != 0) {
        throw py::error_already_set();
    }
    View v;
    bool ok = buffer.ndim == ndim && buffer.itemsize == 8 && buffer.format &&
              std::string(buffer.format) == "d";
    if (ok && ndim == 1) {
        ok = buffer.strides[0] == 8 || buffer.shape[0] <= 1;
        v.rows = buffer.shape[0];
        v.cols = 1;
        v.stride = 1;
    } else if (ok && ndim == 2) {
        ok = (buffer.strides[1] == 8 || buffer.shape[1] <= 1) && buffer.strides[0] % 8 == 0;
        v.rows = buffer.shape[0];
        v.cols = buffer.shape[1];
        v.stride = buffer.strides[0] / 8;
    }
    v.data = static_cast<double*>(buffer.buf);
    PyBuffer_Release(&buffer);
    if (!ok) {
        throw std::invalid_argument(std::string("qpctrl._step: ") + what +
                                    " must be a float64 array with contiguous rows");
    }
    v.owner = py::reinterpret_borrow<py::object>(obj);
    return v;
}

View view_item(const py::dict& d, const char* key, int ndim) {
    if (!d.contains(key)) {
        throw std::invalid_argument(std::string("qpctrl._step: missing array ") + key);
    }
    return view(d[key], key, ndim);
}

// a constraint's rows of the QP: its block of C and its bounds
void row_views(const py::dict& d, View& C, View& lower, View& upper) {
    C = view_item(d, "C", 2);
    lower = view_item(d, "lower", 1);
    upper = view_item(d, "upper", 1);
}

// -- daqp: the daqp wheel's own functions -------------------------------------------------------------
// The Python step's solver is the daqp wheel's extension module, which exports daqp's C functions;
// given their addresses (qpctrl.control.compiled reads them from that module) the compiled step calls
// the same machine code on the same arrays, so the two solves agree to the bit. Otherwise it calls
// its own build of daqp's sources (the same version; another compiler may round differently).
struct DaqpApi {
    void (*allocate_settings)(DAQPWorkspace*) = allocate_daqp_settings;
    int (*setup)(DAQPProblem*, DAQPWorkspace*, c_float*, int) = setup_daqp_main;
    int (*update)(int, DAQPWorkspace*, DAQPProblem*) = daqp_update_ldp;
    void (*solve)(DAQPResult*, DAQPWorkspace*) = daqp_solve;
    void (*free_workspace)(DAQPWorkspace*) = free_daqp_workspace;
    void (*free_ldp)(DAQPWorkspace*) = free_daqp_ldp;
};

// -- numpy's own BLAS --------------------------------------------------------------------------------
// The Python step's sums (H = Jwᵀ Jw, f = Jwᵀ vw, J_c q̇, the dot products) are numpy's, which calls
// its BLAS (OpenBLAS, whose kernels fuse and order the products their own way). Given the addresses
// of the same functions (qpctrl.control.compiled finds them in numpy's OpenBLAS), the compiled step
// makes the same calls with the same arguments as numpy does, and gets the same bits; without them
// it sums in plain loops (the same to rounding).
typedef void (*Syrk)(int, int, int, int64_t, int64_t, double, const double*, int64_t, double,
                     double*, int64_t);
typedef void (*Gemv)(int, int, int64_t, int64_t, double, const double*, int64_t, const double*,
                     int64_t, double, double*, int64_t);
typedef double (*Dot)(int64_t, const double*, int64_t, const double*, int64_t);
typedef void (*Gemm)(int, int, int, int64_t, int64_t, int64_t, double, const double*, int64_t,
                     const double*, int64_t, double, double*, int64_t);
// LAPACK's dgesdd (Fortran, 64-bit integers: numpy's OpenBLAS is ILP64), as numpy's svd calls it
typedef void (*Gesdd)(const char*, const int64_t*, const int64_t*, double*, const int64_t*, double*,
                      double*, const int64_t*, double*, const int64_t*, double*, const int64_t*,
                      int64_t*, int64_t*);
enum { ROW_MAJOR = 101, COL_MAJOR = 102, NO_TRANS = 111, TRANS = 112, UPPER = 121 };

struct Blas {
    Syrk syrk = nullptr;
    Gemv gemv = nullptr;
    Dot dot = nullptr;
    Gemm gemm = nullptr;
    Gesdd gesdd = nullptr;

    // C = AᵀB for A (k × m) and B (k × 3), row-major with row strides lda and 3 (numpy's A.T @ B
    // for a C-contiguous A: dgemm with A transposed)
    void transpose_times(int64_t m, int64_t k, const double* A, int64_t lda, const double* B,
                         double* C) const {
        if (gemm != nullptr) {
            gemm(ROW_MAJOR, TRANS, NO_TRANS, m, 3, k, 1.0, A, lda, B, 3, 0.0, C, 3);
            return;
        }
        for (int64_t i = 0; i < m; ++i) {
            for (int j = 0; j < 3; ++j) {
                double acc = 0.0;
                for (int64_t r = 0; r < k; ++r) acc += A[r * lda + i] * B[3 * r + j];
                C[3 * i + j] = acc;
            }
        }
    }

    // C = op(A) op(B) for 3 × 3 row-major buffers (op: the transpose for TRANS), as numpy's dot and
    // matmul call dgemm on them (a column-major rotation, pinocchio's, is its transpose's buffer)
    void mul33(int ta, int tb, const double* A, const double* B, double* C) const {
        if (gemm != nullptr) {
            gemm(ROW_MAJOR, ta, tb, 3, 3, 3, 1.0, A, 3, B, 3, 0.0, C, 3);
            return;
        }
        for (int i = 0; i < 3; ++i) {
            for (int j = 0; j < 3; ++j) {
                double acc = 0.0;
                for (int k = 0; k < 3; ++k) {
                    const double a = ta == NO_TRANS ? A[3 * i + k] : A[3 * k + i];
                    const double b = tb == NO_TRANS ? B[3 * k + j] : B[3 * j + k];
                    acc += a * b;
                }
                C[3 * i + j] = acc;
            }
        }
    }

    // y = R x for a column-major 3 × 3 R (numpy's matmul of pinocchio's rotation and a vector)
    void col_major_times(const double* R, const double* x, double* y) const {
        if (gemv != nullptr) {
            gemv(COL_MAJOR, NO_TRANS, 3, 3, 1.0, R, 3, x, 1, 0.0, y, 1);
            return;
        }
        for (int i = 0; i < 3; ++i) y[i] = (R[i] * x[0] + R[3 + i] * x[1]) + R[6 + i] * x[2];
    }

    // y = xᵀ A for A (3 × n) row-major with row stride ld (numpy's u @ A: dgemv column-major)
    void vec_times_rows(int64_t n, const double* x, const double* A, int64_t ld, double* y) const {
        if (gemv != nullptr && ld == n) {
            gemv(COL_MAJOR, NO_TRANS, n, 3, 1.0, A, n, x, 1, 0.0, y, 1);
            return;
        }
        for (int64_t c = 0; c < n; ++c) y[c] = x[0] * A[c] + x[1] * A[ld + c] + x[2] * A[2 * ld + c];
    }

    double ddot(int64_t n, const double* x, const double* y) const {
        if (dot != nullptr) return dot(n, x, 1, y, 1);
        double acc = 0.0;
        for (int64_t i = 0; i < n; ++i) acc += x[i] * y[i];
        return acc;
    }

    // y = A x, A (m × n) with contiguous rows (numpy: a C-contiguous matrix times a vector)
    void rows_times(int64_t m, int64_t n, const double* A, int64_t ld, const double* x, double* y) const {
        if (gemv != nullptr && ld == n) {
            gemv(ROW_MAJOR, NO_TRANS, m, n, 1.0, A, n, x, 1, 0.0, y, 1);
            return;
        }
        for (int64_t i = 0; i < m; ++i) {
            double acc = 0.0;
            for (int64_t j = 0; j < n; ++j) acc += A[i * ld + j] * x[j];
            y[i] = acc;
        }
    }
};

// -- small 3-D algebra -----------------------------------------------------------------------------
// log₃(R) of a row-major 3 × 3 buffer: pinocchio's (as its Python binding computes it)
void log3(const double* R, double* w) {
    Eigen::Matrix3d M;
    for (int a = 0; a < 3; ++a) {
        for (int b = 0; b < 3; ++b) M(a, b) = R[3 * a + b];
    }
    const Eigen::Vector3d v = pinocchio::log3(M);
    for (int i = 0; i < 3; ++i) w[i] = v[i];
}

// -- the kinematics: pinocchio's ----------------------------------------------------------------------
// The model is rebuilt here from the Python model's joints (revolute, about x, y, z or an axis) and
// placements, with only the frames the terms read; the algorithms are the ones pinocchio's Python
// bindings call (computeJointJacobians, updateFramePlacements, getFrameJacobian in
// LOCAL_WORLD_ALIGNED), instantiated in the same library (libpinocchio_default of the pin wheel), so
// the placements and Jacobians are the Python step's to the bit.
struct Tree {
    int nq = 0;
    int njoints = 0;
    pinocchio::Model model;
    pinocchio::Data data;
    Eigen::VectorXd q;
    pinocchio::Data::Matrix6x J;
    std::vector<pinocchio::FrameIndex> frames;  // the frames of interest, in the model built here
    std::vector<double> foR, fop;               // their placements at the last update (row-major R)

    static pinocchio::SE3 se3(const py::list& pl) {
        Eigen::Matrix3d R;
        Eigen::Vector3d p;
        for (int a = 0; a < 3; ++a) {
            for (int b = 0; b < 3; ++b) R(a, b) = pl[3 * a + b].cast<double>();
            p(a) = pl[9 + a].cast<double>();
        }
        return pinocchio::SE3(R, p);
    }

    void build(const py::list& parents, const py::list& idx_q, const py::list& placements,
               const py::list& axes, const py::list& kinds, const py::list& frame_specs) {
        njoints = static_cast<int>(parents.size());
        for (int j = 1; j < njoints; ++j) {
            const pinocchio::SE3 M = se3(placements[j]);
            const int parent = parents[j].cast<int>();
            const std::string name = "joint_" + std::to_string(j);
            const std::string kind = kinds[j].cast<std::string>();
            pinocchio::JointIndex id;
            if (kind == "JointModelRX") {
                id = model.addJoint(parent, pinocchio::JointModelRX(), M, name);
            } else if (kind == "JointModelRY") {
                id = model.addJoint(parent, pinocchio::JointModelRY(), M, name);
            } else if (kind == "JointModelRZ") {
                id = model.addJoint(parent, pinocchio::JointModelRZ(), M, name);
            } else if (kind == "JointModelRevoluteUnaligned") {
                py::list ax = axes[j];
                Eigen::Vector3d axis(ax[0].cast<double>(), ax[1].cast<double>(), ax[2].cast<double>());
                id = model.addJoint(parent, pinocchio::JointModelRevoluteUnaligned(axis), M, name);
            } else {
                throw std::invalid_argument("qpctrl._step: joint " + std::to_string(j) + " is a " + kind +
                                            " (compiled: revolute joints)");
            }
            if (static_cast<int>(id) != j || model.joints[id].idx_q() != idx_q[j].cast<int>()) {
                throw std::invalid_argument("qpctrl._step: the joints must come in their model's order");
            }
        }
        nq = model.nq;
        for (auto item : frame_specs) {
            py::tuple fr = item.cast<py::tuple>();
            const auto joint = static_cast<pinocchio::JointIndex>(fr[0].cast<int>());
            const std::string name = "frame_" + std::to_string(frames.size());
            frames.push_back(model.addFrame(
                pinocchio::Frame(name, joint, se3(fr[1].cast<py::list>()), pinocchio::OP_FRAME)));
        }
        data = pinocchio::Data(model);
        q = Eigen::VectorXd::Zero(nq);
        J = pinocchio::Data::Matrix6x::Zero(6, model.nv);
        foR.assign(9 * frames.size(), 0.0);
        fop.assign(3 * frames.size(), 0.0);
    }

    void update(const double* q_in) {
        for (int i = 0; i < nq; ++i) q[i] = q_in[i];
        pinocchio::computeJointJacobians(model, data, q);
        pinocchio::updateFramePlacements(model, data);
        for (size_t f = 0; f < frames.size(); ++f) {
            const pinocchio::SE3& M = data.oMf[frames[f]];
            for (int a = 0; a < 3; ++a) {
                for (int b = 0; b < 3; ++b) foR[9 * f + 3 * a + b] = M.rotation()(a, b);
                fop[3 * f + a] = M.translation()(a);
            }
        }
    }

    // frame f's rotation as pinocchio stores it (column-major)
    const double* rotation(int f) const { return data.oMf[frames[f]].rotation().data(); }

    // ⁰J of frame f (LOCAL_WORLD_ALIGNED, 6 × nq) into J_out, row-major with row stride ld
    void jacobian(int f, double* J_out, py::ssize_t ld) {
        J.setZero();
        pinocchio::getFrameJacobian(model, data, frames[f], pinocchio::LOCAL_WORLD_ALIGNED, J);
        for (int r = 0; r < 6; ++r) {
            for (int c = 0; c < nq; ++c) J_out[r * ld + c] = J(r, c);
        }
    }
};

// -- the terms -------------------------------------------------------------------------------------
enum TaskKind {
    OBJECT_POINT = 0,
    POINT_ON_PLANE = 1,
    OBJECT_POSE = 2,
    JOINT_LIMITS = 3,
    POSTURE = 4,
    DAMPING = 5,
    LINK_POINT = 6
};

// numpy's sum of a contiguous array (its pairwise summation, for the sizes of a joint vector: below
// 8 in order, else 8 partial sums, added as a tree, then the rest in order)
double numpy_sum(const double* a, int n) {
    if (n < 8) {
        double res = 0.0;
        for (int i = 0; i < n; ++i) res += a[i];
        return res;
    }
    if (n > 128) {  // its recursion's first split (not reached by a robot's joints)
        const int n2 = (n / 2) - ((n / 2) % 8);
        return numpy_sum(a, n2) + numpy_sum(a + n2, n - n2);
    }
    double r[8];
    for (int j = 0; j < 8; ++j) r[j] = a[j];
    int i = 8;
    for (; i < n - (n % 8); i += 8) {
        for (int j = 0; j < 8; ++j) r[j] += a[i + j];
    }
    double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for (; i < n; ++i) res += a[i];
    return res;
}

// The joint-limit criterion's arrays (qpctrl.tasks.JointLimitCriterion): per joint
struct Criterion {
    View lower, upper, middle, span, scale, bounded, Z;
    bool steep = true;
    double zone = 0.2, max_step = 0.01;
    std::vector<double> g, terms;

    // Zghal's term Δ²/(4(q_max − q)(q − q_min)) and its derivative at x, joint i
    void zghal(int i, double x, double& value, double& slope) const {
        const double above = upper[i] - x, below = x - lower[i];
        const double s2 = span[i] * span[i];
        value = s2 / (4.0 * above * below);
        slope = s2 * (2.0 * x - upper[i] - lower[i]);
        slope /= 4.0 * (above * above) * (below * below);
    }

    double edge(int i, double x) const {
        return x > middle[i] ? upper[i] - zone * span[i] : lower[i] + zone * span[i];
    }

    double value(const double* q, int nq) {  // φ(q) (inf at or beyond a limit: steep)
        if (!steep) {
            for (int i = 0; i < nq; ++i) {
                const double d = q[i] - middle[i];
                terms[i] = scale[i] * (d * d);
            }
            return 0.5 * numpy_sum(terms.data(), nq);
        }
        for (int i = 0; i < nq; ++i) {
            if (bounded[i] != 0.0 && (q[i] >= upper[i] || q[i] <= lower[i])) return INFINITY;
        }
        for (int i = 0; i < nq; ++i) {
            const double e = edge(i, q[i]);
            const bool inside = bounded[i] != 0.0 && std::fabs(q[i] - middle[i]) > std::fabs(e - middle[i]);
            double v, sl, at, at_slope;
            zghal(i, q[i], v, sl);
            zghal(i, e, at, at_slope);
            terms[i] = inside ? v - at - at_slope * (q[i] - e) : 0.0;
        }
        return numpy_sum(terms.data(), nq);
    }

    void gradient(const double* q, int nq) {
        for (int i = 0; i < nq; ++i) {
            if (!steep) {
                g[i] = scale[i] * (q[i] - middle[i]);
                continue;
            }
            const double qc = std::fmin(std::fmax(q[i], lower[i] + 1e-6), upper[i] - 1e-6);
            double v, slope, at_v, at;
            zghal(i, qc, v, slope);
            const double e = edge(i, qc);
            zghal(i, e, at_v, at);
            const bool inside = bounded[i] != 0.0 && std::fabs(qc - middle[i]) > std::fabs(e - middle[i]);
            g[i] = inside ? slope - at : 0.0;
        }
    }
};

struct TaskTerm {
    int kind;
    View J, v, error;       // the task's block of rows (A or Js), its v*, its error
    View target;            // point: p_ref (3); pose: [p_ref; R_ref row-major] (12)
    View target_velocity;   // point: 3; pose: 6
    View plane;             // plane: [u (3); u̇ (3); d; ḋ]
    double gain = 1.0;
    Criterion criterion;    // the joint-limit criterion's
    std::vector<int> index;  // posture: its joints
    int point = -1;          // link point: which of Step::points
    py::object task;         // link point: the Python task (its _has_target, set at the first fill)
    bool has_target = true;
};

// A point fixed on a link (qpctrl.kinematics.LinkPoint): its position and ⁰J_p at the last update
struct Point {
    int frame = -1;  // in Tree::frames
    View offset;     // in the frame's axes
    double p[3] = {0, 0, 0};
    std::vector<double> J;  // 3 × nq
    std::vector<double> Jf;  // the frame's 6 × nq
};

// A hard half-space row n·(p + J_p q̇ dt) ≥ d (qpctrl.constraints.LinkHalfSpace)
struct HalfSpace {
    int point = -1;
    double normal[3] = {0, 0, 1}, offset = 0.0, gain = 1.0, margin = 0.0;
    View C, lower, upper;  // its row of the QP's C, its bounds
};

// One row of a singularity barrier (qpctrl.constraints.SingularityBarrier): σ_min of an arm's
// Jacobian (J_A or J_B over the arm's columns, 6 × m) through LAPACK's dgesdd as numpy's svd calls
// it (full_matrices=False: jobz 'S', the matrix copied column-major, the workspace numpy's query
// asks for), or Eigen's JacobiSVD without numpy's LAPACK (the same to rounding)
struct BarrierRow {
    int side = 0;           // 0: J_A, 1: J_B
    std::vector<int> cols;  // the arm's columns of q
    int64_t m = 0, k = 0;   // 6 × m, k = min(6, m) singular values
    std::vector<double> J, A, s, U, VT, work, K, JK, zK, later, earlier, S, T, g;
    std::vector<int64_t> iwork;
    int64_t lwork = 1;
};

struct Barrier {
    std::vector<BarrierRow> rows;
    double threshold = 0.02, gain = 0.1;
    View C, lower, upper;  // its rows of the QP's C (dim × nq), its bounds
    View sigma, gradient;  // the constraint's own record (sigma, _gradient)
};

struct Step {
    Tree tree;
    int nq = 0, n = 0, n_in = 0, n_eq = 0, m = 0;
    // the QP's arrays (qpctrl.control.qp.QP)
    View H, f, rows, upper, lower, Js, vs, sw_rows, Jw, vw, neg_sw, H_diagonal;
    // frames of interest: 0 = A, 1 = B, 2, 3 = the object frames (if the model has them)
    int fa_obj = -1, fb_obj = -1;
    View obj_Ra;  // the object's orientation in frame A
    std::vector<double> J_A, J_B, J_oa, J_ob, J_obj;  // 6 × nq each
    double obj_p[3] = {0, 0, 0}, obj_R[9] = {0};
    bool obj_needed = false;
    // the closure
    bool has_closure = false, closure_hard = true, drift = true, closure_all_rows = true;
    std::vector<int> closure_rows;
    View closure_C, closure_b, closure_error, predicted, last_qdot;
    double closure_gain = 1.0, jump = 0.05, check_step2 = 1e-4, check_change = 2.5e-6;
    int max_corrections = 6;
    // the tasks, the link points and half-spaces, and the damping μ of the soft tasks
    std::vector<TaskTerm> tasks;
    std::vector<Point> points;
    std::vector<HalfSpace> half_spaces;
    std::vector<Barrier> barriers;
    struct Damping {
        View error;
        bool lm = false;
        View lm_weight;
        bool sr_scalar = true;
        double sr = 0.0;
        View sr_weight;
        std::vector<double> squares;  // e ∘ e
    };
    std::vector<Damping> damping;
    // the soft tasks' adaptive damping ν (Controller._adapt and _progress_step): the controller's
    // state [ν, r, ‖e‖²_W, tag, judged] and last q̇, this layout's damped rows of Js, their entries
    // of the errors' buffer and weights, and the layout's tag
    View progress_state, progress_qdot, errors_buffer;
    std::vector<int> progress_rows, progress_errors;
    std::vector<double> progress_w, progress_e, progress_we, progress_J, progress_Jq, progress_new,
        progress_ones;
    double progress_tag = -1.0, nu_max = 1e6, progress_floor = 1e-6, energy_floor = 0.0;
    double reversal_floor = 0.0, reversal_share = 0.01, nu_memory = 1.0;

    // qpctrl.control.assembly.judged
    bool judged(double rate, double energy, double dt) const {
        return energy > energy_floor && std::fabs(rate) * dt > progress_floor * energy;
    }
    // the boxes
    View lb, ub, base_lb, base_ub;
    bool has_limits = false;
    View q_lower, q_upper;  // the position limits' own (with their margin)
    double limit_gain = 1.0, limit_dt = -1.0;
    std::vector<double> k_lower, k_upper, k_span, t;
    View robot_lower, robot_upper;  // the model's limits (for the integration's clip)
    bool limited = false;           // position limits and a QP backend
    Blas blas;
    // daqp
    DaqpApi daqp;
    DAQPWorkspace work{};
    DAQPProblem problem{};
    std::vector<int> sense;
    std::vector<double> x, lam;
    bool ready = false;
    bool has_work = false;
    // the last step
    int exitflag = 0, iterations = 0;
    double solve_time = 0.0;
    double change2 = 0.0;
    bool refined = false;
    bool inside = false;
    std::vector<double> diff;  // q̇ − q̇_last

    ~Step() {
        if (has_work) {
            daqp.free_workspace(&work);
            daqp.free_ldp(&work);
        } else if (work.settings != nullptr) {
            free(work.settings);
        }
    }

    // the closure's settings (LoopClosure's attributes of the same names)
    void closure_settings(const py::dict& c) {
        drift = c["drift_compensation"].cast<bool>();
        closure_gain = c["gain"].cast<double>();
        jump = c["jump"].cast<double>();
        check_step2 = c["check_step2"].cast<double>();
        check_change = c["check_change"].cast<double>();
        max_corrections = c["max_corrections"].cast<int>();
    }

    // -- kinematics and fills ---------------------------------------------------------------------
    // the object point and J_tsk (eq. 30) from its two frames in the model (ObjectFrame's own way):
    // J = ½ (⁰J_obj,A + ⁰J_obj,B), p = ½ (p_a + p_b); its orientation R = R_A R_a
    void object_update() {
        tree.jacobian(fa_obj, J_oa.data(), nq);
        tree.jacobian(fb_obj, J_ob.data(), nq);
        for (int i = 0; i < 6 * nq; ++i) J_obj[i] = (J_oa[i] + J_ob[i]) * 0.5;
        for (int i = 0; i < 3; ++i) obj_p[i] = (tree.fop[3 * fa_obj + i] + tree.fop[3 * fb_obj + i]) * 0.5;
        blas.mul33(TRANS, NO_TRANS, tree.rotation(0), obj_Ra.data, obj_R);
    }

    // LinkPoint.update: r = R offset, p = p_f + r, J = J_f[:3] − [r]× J_f[3:]
    void point_update(Point& pt) {
        tree.jacobian(pt.frame, pt.Jf.data(), nq);
        double r[3];
        blas.col_major_times(tree.rotation(pt.frame), pt.offset.data, r);
        const double* pf = &tree.fop[3 * pt.frame];
        for (int i = 0; i < 3; ++i) pt.p[i] = pf[i] + r[i];
        const double* J = pt.Jf.data();
        for (int c = 0; c < nq; ++c) {
            const double w0 = J[3 * nq + c], w1 = J[4 * nq + c], w2 = J[5 * nq + c];
            pt.J[c] = J[c] - (r[1] * w2 - r[2] * w1);
            pt.J[nq + c] = J[nq + c] - (r[2] * w0 - r[0] * w2);
            pt.J[2 * nq + c] = J[2 * nq + c] - (r[0] * w1 - r[1] * w0);
        }
    }

    // LinkHalfSpace.rows: nᵀ J_p q̇ ≥ −gain (n·p − d − margin) / dt
    void fill_half_space(HalfSpace& h, double dt) {
        const Point& pt = points[h.point];
        const double gap = blas.ddot(3, h.normal, pt.p) - h.offset;
        blas.vec_times_rows(nq, h.normal, pt.J.data(), nq, h.C.data);
        h.lower[0] = -h.gain * (gap - h.margin) / dt;
        h.upper[0] = INFINITY;
    }

    // σ, u, v of a barrier row's J (its smallest singular value and vectors): false if dgesdd did
    // not converge (numpy's svd raises then)
    bool smallest_singular(BarrierRow& r, double& sigma, const double*& u, const double*& v) {
        const int64_t m = r.m, k = r.k;
        if (blas.gesdd != nullptr) {
            for (int64_t c = 0; c < m; ++c) {
                for (int i = 0; i < 6; ++i) r.A[6 * c + i] = r.J[i * m + c];  // column-major
            }
            const char jobz = 'S';
            const int64_t rows = 6, ldvt = k;
            int64_t info = 0;
            blas.gesdd(&jobz, &rows, &m, r.A.data(), &rows, r.s.data(), r.U.data(), &rows,
                       r.VT.data(), &ldvt, r.work.data(), &r.lwork, r.iwork.data(), &info);
            if (info != 0) return false;
            sigma = r.s[k - 1];
            u = &r.U[6 * (k - 1)];  // U's last column (column-major, 6 × k)
            for (int64_t j = 0; j < m; ++j) r.g[j] = r.VT[(k - 1) + k * j];  // Vᵀ's last row
            v = r.g.data();
            return true;
        }
        Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>> J(
            r.J.data(), 6, m);
        Eigen::JacobiSVD<Eigen::MatrixXd> svd(J, Eigen::ComputeThinU | Eigen::ComputeThinV);
        sigma = svd.singularValues()[k - 1];
        for (int i = 0; i < 6; ++i) r.U[i] = svd.matrixU()(i, k - 1);
        for (int64_t j = 0; j < m; ++j) r.g[j] = svd.matrixV()(j, k - 1);
        u = r.U.data();
        v = r.g.data();
        return true;
    }

    // SingularityBarrier.rows: ∇σ q̇ ≥ gain (σ₀ − σ) / dt per arm, ∇σ by sigma_gradient (its
    // formula in its order: two products with [u]×, the cumulative sums, the sums over x, y, z)
    bool fill_barrier(Barrier& b, double dt) {
        const py::ssize_t dim = static_cast<py::ssize_t>(b.rows.size());
        for (py::ssize_t k = 0; k < dim; ++k) std::memset(&b.C(k, 0), 0, sizeof(double) * nq);
        for (py::ssize_t k = 0; k < dim; ++k) {
            BarrierRow& r = b.rows[k];
            const int64_t m = r.m;
            const double* full = r.side == 0 ? J_A.data() : J_B.data();
            for (int i = 0; i < 6; ++i) {
                for (int64_t c = 0; c < m; ++c) r.J[i * m + c] = full[i * nq + r.cols[c]];
            }
            double sigma = 0.0;
            const double* u = nullptr;
            const double* v = nullptr;
            if (!smallest_singular(r, sigma, u, v)) return false;
            double* K = r.K.data();  // [[u_l]×; [u_a]×], 6 × 3
            for (int h = 0; h < 2; ++h) {
                const double x = u[3 * h], y = u[3 * h + 1], z = u[3 * h + 2];
                double* Kh = K + 9 * h;
                Kh[0] = 0.0, Kh[1] = -z, Kh[2] = y;
                Kh[3] = z, Kh[4] = 0.0, Kh[5] = -x;
                Kh[6] = -y, Kh[7] = x, Kh[8] = 0.0;
            }
            blas.transpose_times(m, 6, r.J.data(), m, K, r.JK.data());          // J.T @ K
            blas.transpose_times(m, 3, r.J.data() + 3 * m, m, K, r.zK.data());  // z @ K[:3]
            for (int64_t j = 0; j < m; ++j) {
                for (int c = 0; c < 3; ++c) {
                    r.later[3 * j + c] = v[j] * r.JK[3 * j + c];
                    r.earlier[3 * j + c] = v[j] * r.zK[3 * j + c];
                }
            }
            for (int c = 0; c < 3; ++c) {  // Σ_{j ≥ i} (a reversed cumsum), Σ_{j < i} = cumsum − own
                double acc = r.later[3 * (m - 1) + c];
                r.S[3 * (m - 1) + c] = acc;
                for (int64_t j = m - 2; j >= 0; --j) {
                    acc += r.later[3 * j + c];
                    r.S[3 * j + c] = acc;
                }
                acc = r.earlier[c];
                r.T[c] = acc - r.earlier[c];
                for (int64_t j = 1; j < m; ++j) {
                    acc += r.earlier[3 * j + c];
                    r.T[3 * j + c] = acc - r.earlier[3 * j + c];
                }
            }
            double* C = &b.C(k, 0);
            const double* J = r.J.data();
            for (int64_t i = 0; i < m; ++i) {
                const double* Si = &r.S[3 * i];
                const double* Ti = &r.T[3 * i];
                const double za = J[3 * m + i] * Si[0], zb = J[4 * m + i] * Si[1],
                             zc = J[5 * m + i] * Si[2];
                const double aa = J[i] * Ti[0], ab = J[m + i] * Ti[1], ac = J[2 * m + i] * Ti[2];
                C[r.cols[i]] = ((za + zb) + zc) - ((aa + ab) + ac);
            }
            b.sigma[k] = sigma;
            b.lower[k] = b.gain * (b.threshold - sigma) / dt;
            b.upper[k] = INFINITY;
        }
        for (py::ssize_t k = 0; k < dim; ++k) {
            std::memcpy(&b.gradient(k, 0), &b.C(k, 0), sizeof(double) * nq);
        }
        return true;
    }

    void fill_closure(double dt, bool continuing) {
        double* e = closure_error.data;
        const double* pA = &tree.fop[0];
        const double* pB = &tree.fop[3];
        for (int i = 0; i < 3; ++i) e[i] = pA[i] - pB[i];
        double Rrel[9];  // R_A.dot(R_Bᵀ) (numpy, on pinocchio's column-major rotations)
        blas.mul33(TRANS, NO_TRANS, tree.rotation(0), tree.rotation(1), Rrel);
        log3(Rrel, e + 3);
        const int mc = static_cast<int>(closure_rows.size());
        for (int r = 0; r < mc; ++r) {
            const int row = closure_rows[r];
            double* C = &closure_C(r, 0);
            const double* a = &J_A[row * nq];
            const double* b = &J_B[row * nq];
            for (int c = 0; c < nq; ++c) C[c] = a[c] - b[c];
            const double er = e[row];
            double rhs;
            if (continuing) {
                rhs = er * (-(closure_gain + 1.0) / dt);
                rhs += predicted[r];
            } else {
                rhs = er * (-closure_gain / dt);
            }
            closure_b[r] = rhs;
        }
        refined = false;
    }

    const double* q_now = nullptr;  // the step's q (for the joint-space terms)

    void fill_task(TaskTerm& t, double dt) {
        double* e = t.error.data;
        const double k = t.gain / dt;
        if (t.kind == OBJECT_POINT) {
            for (int i = 0; i < 3; ++i) e[i] = t.target[i] - obj_p[i];
            for (int i = 0; i < 3; ++i) {
                std::memcpy(&t.J(i, 0), &J_obj[i * nq], sizeof(double) * nq);
                t.v[i] = e[i] * k + t.target_velocity[i];
            }
        } else if (t.kind == POINT_ON_PLANE) {
            const double* u = t.plane.data;
            const double* du = u + 3;
            const double d = u[6], dd = u[7];
            e[0] = d - blas.ddot(3, u, obj_p);
            blas.vec_times_rows(nq, u, J_obj.data(), nq, &t.J(0, 0));  // uᵀ J_tsk[:3]
            t.v[0] = dd - blas.ddot(3, du, obj_p) + k * e[0];
        } else if (t.kind == POSTURE) {  // e = q_ref − q[index], J = the joints' unit rows
            const int m_t = static_cast<int>(t.index.size());
            for (int i = 0; i < m_t; ++i) {
                e[i] = t.target[i] - q_now[t.index[i]];
                double* row = &t.J(i, 0);
                std::memset(row, 0, sizeof(double) * nq);
                row[t.index[i]] = 1.0;
                t.v[i] = e[i] * k;
            }
        } else if (t.kind == DAMPING) {  // J = I, v* = 0
            for (int i = 0; i < nq; ++i) {
                double* row = &t.J(i, 0);
                std::memset(row, 0, sizeof(double) * nq);
                row[i] = 1.0;
                t.v[i] = 0.0;
            }
        } else if (t.kind == LINK_POINT) {  // e = p_ref − p, J = ⁰J_p
            const Point& pt = points[t.point];
            // (a target set since this plan read the flag: set_target, or another layout's step)
            if (!t.has_target) t.has_target = t.task.attr("_has_target").cast<bool>();
            if (!t.has_target) {  // hold where the point is when first used
                for (int i = 0; i < 3; ++i) t.target[i] = pt.p[i];
                t.has_target = true;
                py::setattr(t.task, "_has_target", py::bool_(true));
            }
            for (int i = 0; i < 3; ++i) {
                e[i] = t.target[i] - pt.p[i];
                std::memcpy(&t.J(i, 0), &pt.J[i * nq], sizeof(double) * nq);
                t.v[i] = e[i] * k + t.target_velocity[i];
            }
        } else if (t.kind == JOINT_LIMITS) {  // Z dt = −gain φ ∇φ / ‖∇φ‖², capped; J = I
            Criterion& c = t.criterion;
            c.gradient(q_now, nq);
            for (int i = 0; i < nq; ++i) e[i] = -c.g[i];
            const double norm2 = blas.ddot(nq, c.g.data(), c.g.data());
            double excess = norm2 > 0.0 ? std::fmax(0.0, c.value(q_now, nq)) : 0.0;
            if (!std::isfinite(excess)) excess = 1.0 / t.gain;  // beyond a limit: the capped step
            const double step = norm2 > 0.0 ? t.gain * excess / norm2 : 0.0;
            double biggest = 0.0;
            for (int i = 0; i < nq; ++i) {
                c.Z[i] = e[i] * step;
                biggest = std::fmax(biggest, std::fabs(c.Z[i]));
            }
            if (biggest > c.max_step) {
                const double scale = c.max_step / biggest;
                for (int i = 0; i < nq; ++i) c.Z[i] *= scale;
            }
            for (int i = 0; i < nq; ++i) {
                c.Z[i] /= dt;
                t.v[i] = c.Z[i];
                double* row = &t.J(i, 0);
                std::memset(row, 0, sizeof(double) * nq);
                row[i] = 1.0;
            }
        } else {  // OBJECT_POSE: e = [p_ref − p; R log₃(Rᵀ R_ref)]
            const double* tp = t.target.data;
            const double* tR = tp + 3;
            for (int i = 0; i < 3; ++i) e[i] = tp[i] - obj_p[i];
            double Rt_ref[9], w[3];  // R.T @ R_ref (R_ref column-major, as pinocchio's SE3 holds it)
            blas.mul33(TRANS, TRANS, obj_R, tR, Rt_ref);
            log3(Rt_ref, w);
            blas.rows_times(3, 3, obj_R, 3, w, e + 3);  // R @ w
            for (int i = 0; i < 6; ++i) {
                std::memcpy(&t.J(i, 0), &J_obj[i * nq], sizeof(double) * nq);
                t.v[i] = e[i] * k + t.target_velocity[i];
            }
        }
    }

    void fill_boxes(const double* q, double dt, bool was_inside) {
        double* l = lb.data;
        double* u = ub.data;
        if (has_limits) {
            if (dt != limit_dt) {
                limit_dt = dt;
                for (int i = 0; i < nq; ++i) {
                    k_lower[i] = q_lower[i] * (limit_gain / dt);
                    k_upper[i] = q_upper[i] * (limit_gain / dt);
                    k_span[i] = k_upper[i] - k_lower[i];
                }
            }
            const double kq = -limit_gain / dt;
            for (int i = 0; i < nq; ++i) {
                double ti = q[i] * kq;
                ti += k_lower[i];
                l[i] = std::fmax(base_lb[i], ti);
                ti += k_span[i];
                u[i] = std::fmin(base_ub[i], ti);
            }
        } else {
            for (int i = 0; i < nq; ++i) {
                l[i] = base_lb[i];
                u[i] = base_ub[i];
            }
        }
        if (!was_inside) {  // q outside its range faster than the velocity bound brings it back
            for (int i = 0; i < nq; ++i) {
                if (l[i] > u[i]) {
                    const double value = l[i] < 0.0 ? l[i] : u[i];
                    l[i] = value;
                    u[i] = value;
                }
            }
        }
    }

    void cost() {
        const py::ssize_t ns = Js.rows;
        for (py::ssize_t s = 0; s < ns; ++s) {
            for (int c = 0; c < n; ++c) Jw(s, c) = Js(s, c) * sw_rows(s, c);
            vw[s] = vs[s] * neg_sw[s];
        }
        if (blas.syrk != nullptr && blas.gemv != nullptr && Jw.stride == n && H.stride == n) {
            // numpy's JwT.dot(Jw, out=H): syrk on the upper triangle, mirrored; JwT.dot(vw): gemv
            blas.syrk(ROW_MAJOR, UPPER, TRANS, n, ns, 1.0, Jw.data, n, 0.0, H.data, n);
            for (int i = 0; i < n; ++i) {
                for (int j = i + 1; j < n; ++j) H(j, i) = H(i, j);
            }
            blas.gemv(COL_MAJOR, NO_TRANS, n, ns, 1.0, Jw.data, n, vw.data, 1, 0.0, f.data, 1);
        } else {
            for (int i = 0; i < n; ++i) {
                for (int j = i; j < n; ++j) {
                    double acc = 0.0;
                    for (py::ssize_t s = 0; s < ns; ++s) acc += Jw(s, i) * Jw(s, j);
                    H(i, j) = acc;
                    H(j, i) = acc;
                }
                double acc = 0.0;
                for (py::ssize_t s = 0; s < ns; ++s) acc += Jw(s, i) * vw[s];
                f[i] = acc;
            }
        }
        if (damping.empty()) return;
        double mu = 0.0;
        for (Damping& d : damping) {
            const py::ssize_t m_e = d.error.rows;
            if (d.lm || !d.sr_scalar) {
                for (py::ssize_t i = 0; i < m_e; ++i) d.squares[i] = d.error[i] * d.error[i];
            }
            if (d.lm) mu += blas.ddot(m_e, d.squares.data(), d.lm_weight.data);  // eᵀWe
            if (d.sr_scalar) {
                mu += d.sr * std::sqrt(blas.ddot(m_e, d.error.data, d.error.data));  // k w ‖e‖
            } else {
                mu += std::sqrt(blas.ddot(m_e, d.squares.data(), d.sr_weight.data));
            }
        }
        const double scaled = progress_state.data[0] * mu;  // ν μ
        for (int i = 0; i < nq; ++i) H(i, i) += scaled;
    }

    // Assembly.progress: (r, E) = (Σ eᵀW J q̇, Σ eᵀWe) over the damped rows, as numpy sums them
    void progress(const double* qd, double& rate, double& energy) {
        const int64_t m = static_cast<int64_t>(progress_rows.size());
        for (int64_t r = 0; r < m; ++r) {
            progress_e[r] = errors_buffer[progress_errors[r]];
            progress_we[r] = progress_w[r] * progress_e[r];
            const double* row = &Js(progress_rows[r], 0);
            std::copy(row, row + nq, progress_J.data() + r * nq);
        }
        if (m == 1) {  // numpy's matmul of one row and a vector: a dot product
            progress_Jq[0] = blas.ddot(nq, progress_J.data(), qd);
        } else {
            blas.rows_times(m, nq, progress_J.data(), nq, qd, progress_Jq.data());
        }
        rate = blas.ddot(m, progress_we.data(), progress_Jq.data());
        energy = blas.ddot(m, progress_we.data(), progress_e.data());
    }

    // Controller._adapt: ν from the last step's q̇ measured against this step's fill
    void adapt(double dt) {
        double* st = progress_state.data;
        if (st[4] != 0.0 || st[3] != progress_tag || progress_rows.empty()) return;
        st[4] = 1.0;
        const double r0 = st[1];
        if (!(r0 > 0.0 && judged(r0, st[2], dt))) return;
        double r1 = 0.0, energy = 0.0;
        progress(progress_qdot.data, r1, energy);
        const double rho = r1 / r0;
        const double nu = st[0];
        if (rho < 0.0) {
            st[0] = std::fmin(nu_max, nu * std::fmin((1.0 - rho) / 0.75, 10.0));
            st[5] = std::fmax(st[5], st[0]);
        } else if (rho > 0.5) {
            st[0] = std::fmax(st[5], nu * std::fmax((1.0 - rho) / 0.75, 0.25));
        }
    }

    // Controller._progress_step (or the tag cleared for a layout without damped rows)
    void progress_step(const double* qd, double dt) {
        double* st = progress_state.data;
        if (progress_rows.empty()) {
            st[3] = -1.0;
            return;
        }
        double* last = progress_qdot.data;
        double rate = 0.0, energy = 0.0;
        progress(qd, rate, energy);
        if (st[3] == progress_tag && energy > energy_floor) {
            const double n_new = blas.ddot(nq, qd, qd), n_old = blas.ddot(nq, last, last);
            if (std::fmin(n_new, n_old) * (dt * dt) > reversal_floor) {
                // the joints that reverse, their share of |q̇ₖ| |q̇ₖ₋₁| (numpy's sum as a dot with ones)
                double* products = progress_new.data();
                for (int i = 0; i < nq; ++i) products[i] = std::fmin(qd[i] * last[i], 0.0);
                const double reversing = -blas.ddot(nq, products, progress_ones.data());
                const double share = reversing / std::sqrt(n_new * n_old);
                if (share > reversal_share) {
                    st[0] = std::fmin(nu_max, st[0] * (1.0 + 2.0 * std::sqrt(share)));
                    st[5] = std::fmax(st[5], st[0]);
                }
            }
        }
        st[5] = std::fmax(1.0, st[5] * std::fmax(0.0, 1.0 - dt / nu_memory));
        st[1] = rate;
        st[2] = energy;
        std::copy(qd, qd + nq, last);
        st[3] = progress_tag;
    }

    // -- the solve: daqp.Model's setup / update(H=...) / solve, as qpctrl's DaqpDirect calls them --
    bool solve() {
        const auto start = std::chrono::steady_clock::now();
        const bool found = solve_untimed();
        solve_time = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        return found;
    }

    bool solve_untimed() {
        // qp.sync(): the equalities' lower bounds are their upper ones
        for (int i = 0; i < n_eq; ++i) lower[n + n_in + i] = upper[n + n_in + i];
        int flag;
        if (ready) {
            problem.sense = work.sense;  // warm: the last solve's active set
            flag = daqp.update(DAQP_UPDATE_Rinv | DAQP_UPDATE_sense, &work, &problem);
        } else {
            for (int i = 0; i < n + n_in; ++i) sense[i] = 0;  // cold: no constraint assumed active
            for (int i = n + n_in; i < m; ++i) sense[i] = 5;
            problem.n = n;
            problem.m = m;
            problem.ms = n;
            problem.H = H.data;
            problem.f = f.data;
            problem.A = rows.data;
            problem.bupper = upper.data;
            problem.blower = lower.data;
            problem.sense = sense.data();
            problem.break_points = nullptr;
            problem.nh = 0;
            problem.problem_type = 0;
            DAQPSettings saved;
            bool restore = work.settings != nullptr;
            if (restore) saved = *work.settings;
            if (has_work) {
                daqp.free_workspace(&work);
                daqp.free_ldp(&work);
            } else if (work.settings != nullptr) {
                free(work.settings);
                work.settings = nullptr;
            }
            daqp.allocate_settings(&work);
            if (restore) *work.settings = saved;
            double setup_time = 0.0;
            flag = daqp.setup(&problem, &work, &setup_time, 0);
            if (flag < 0) {
                daqp.allocate_settings(&work);
                if (restore) *work.settings = saved;
                has_work = false;
            } else {
                if (restore) *work.settings = saved;
                has_work = true;
            }
        }
        if (flag < 0) {  // found before iterating (crossed bounds, H not positive definite)
            exitflag = flag;
            iterations = 0;
            ready = false;
            return false;
        }
        DAQPResult res{};
        res.x = x.data();
        res.lam = lam.data();
        daqp.solve(&res, &work);
        exitflag = res.exitflag;
        iterations = res.iter;
        ready = exitflag == 1 || exitflag == 2;
        return ready;
    }

    // -- after the solve ----------------------------------------------------------------------------
    bool needs_refinement() {  // LoopClosure.needs_refinement on the QP's x
        if (!has_closure || !closure_hard) return false;
        if (!drift) {
            change2 = 0.0;
            return false;
        }
        for (int i = 0; i < nq; ++i) diff[i] = x[i] - last_qdot[i];
        change2 = blas.ddot(nq, diff.data(), diff.data());
        return change2 > jump * jump;
    }

    // the rest of the step from the solve's x: 0 done, 3 the fast-step projection is needed (q̇ in
    // qdot), 4 q̇ is not finite
    int finish(const double* q, double dt, double* qdot, double* q_next) {
        for (int i = 0; i < nq; ++i) {
            double v = std::fmax(x[i], lb[i]);
            v = std::fmin(v, ub[i]);
            qdot[i] = v;
        }
        const double s2 = blas.ddot(nq, qdot, qdot);
        if (!std::isfinite(s2)) return 4;
        if (has_closure && closure_hard && max_corrections > 0) {
            const double dt2 = dt * dt;
            if (refined || s2 * dt2 > check_step2 ||
                s2 * change2 * dt2 * dt2 > check_change * check_change) {
                return 3;
            }
        }
        integrate(q, dt, qdot, q_next);
        return 0;
    }

    void integrate(const double* q, double dt, const double* qdot, double* q_next) {
        for (int i = 0; i < nq; ++i) q_next[i] = qdot[i] * dt + q[i];
        const double* lo = robot_lower.data;
        const double* hi = robot_upper.data;
        if (limited && inside) {  // q inside and q̇ within its bounds: only rounding can cross
            for (int i = 0; i < nq; ++i) {
                q_next[i] = std::fmax(std::fmin(q_next[i], hi[i]), lo[i]);
            }
        } else {
            double margin = INFINITY;
            for (int i = 0; i < nq; ++i) margin = std::fmin(margin, std::fmin(q_next[i] - lo[i], hi[i] - q_next[i]));
            if (limited && margin < 0.0) {  // never further outside; back as the bounds allow
                margin = INFINITY;
                for (int i = 0; i < nq; ++i) {
                    const double a = std::fmin(lo[i], q[i]), b = std::fmax(hi[i], q[i]);
                    q_next[i] = std::fmin(std::fmax(q_next[i], a), b);
                    margin = std::fmin(margin, std::fmin(q_next[i] - lo[i], hi[i] - q_next[i]));
                }
            }
            inside = margin >= 0.0;
        }
        if (has_closure && drift) {  // LoopClosure.after_step: e_predicted / dt = J_c q̇ + e / dt
            const int mc = static_cast<int>(closure_rows.size());
            blas.rows_times(mc, nq, closure_C.data, closure_C.stride, qdot, predicted.data);
            for (int r = 0; r < mc; ++r) predicted[r] += closure_error[closure_rows[r]] * (1.0 / dt);
            for (int i = 0; i < nq; ++i) last_qdot[i] = qdot[i];
        }
    }

    // -- a step's passes, in the Python step's order (the step and phase_times both run these) --
    // the kinematics pass: pinocchio's, then the loop frames', the object's and the link points'
    void kinematics(const double* q) {
        q_now = q;
        tree.update(q);
        tree.jacobian(0, J_A.data(), nq);
        tree.jacobian(1, J_B.data(), nq);
        if (obj_needed) object_update();
        for (Point& pt : points) point_update(pt);
    }

    // every term's rows and the boxes (false: a barrier's SVD did not converge)
    bool fill(const double* q, double dt, bool was_inside, bool continuing) {
        for (TaskTerm& t : tasks) fill_task(t, dt);
        if (has_closure) fill_closure(dt, continuing);
        for (HalfSpace& h : half_spaces) fill_half_space(h, dt);
        for (Barrier& b : barriers) {
            if (!fill_barrier(b, dt)) return false;
        }
        fill_boxes(q, dt, was_inside);
        return true;
    }
};

// numpy's svd's error, raised where it would raise it (dgesdd did not converge)
[[noreturn]] void svd_error() {
    py::object error = py::module_::import("numpy.linalg").attr("LinAlgError");
    PyErr_SetString(error.ptr(), "SVD did not converge");
    throw py::error_already_set();
}

// the data of a 1-D float64 array of n: a C-contiguous, aligned numpy array of numpy's own native
// float64 descriptor directly (the step's q, closure._q_next), any other through the buffer protocol
double* array_data(const py::handle& obj, py::ssize_t n, const char* what, bool writable) {
    auto& api = py::detail::npy_api::get();
    static PyObject* const float64 = api.PyArray_DescrFromType_(py::detail::npy_api::NPY_DOUBLE_);
    if (api.PyArray_Check_(obj.ptr())) {
        auto* a = py::detail::array_proxy(obj.ptr());
        const int need = py::detail::npy_api::NPY_ARRAY_C_CONTIGUOUS_ |
                         py::detail::npy_api::NPY_ARRAY_ALIGNED_ |
                         (writable ? py::detail::npy_api::NPY_ARRAY_WRITEABLE_ : 0);
        if (a->descr == float64 && a->nd == 1 && a->dimensions[0] == n && (a->flags & need) == need) {
            return reinterpret_cast<double*>(a->data);
        }
    }
    View v = view(obj, what, 1, writable);
    if (v.rows != n) throw std::invalid_argument(std::string("qpctrl._step: ") + what + " has the wrong size");
    return v.data;
}

double* out_array(const py::handle& obj, py::ssize_t n, const char* what) {
    return array_data(obj, n, what, true);
}

const double* in_array(const py::handle& obj, py::ssize_t n, const char* what) {
    return array_data(obj, n, what, false);
}

}  // namespace

class CompiledStep {
  public:
    explicit CompiledStep(const py::dict& spec);
    // One step from q (float64, nq): returns 0 done (q̇ and q_next written), 1 the solve failed,
    // 2 the closure's drift model is needed (refine, then resolve), 3 the projection of a fast step
    // is needed (q̇ written), 4 q̇ is not finite (written).
    int step(const py::handle& q, double dt, bool was_inside, bool continuing, const py::handle& qdot,
             const py::handle& q_next);
    int step_at(const double* q, double dt, bool was_inside, bool continuing, double* qdot,
                double* q_next);
    int resolve(const py::handle& q, double dt, const py::handle& qdot, const py::handle& q_next);
    // The whole step of Controller._compiled_step when nothing is handed back: step() into new q̇
    // and q arrays, then the StepResult (its fields as the Python step sets them, the QP's snapshot)
    // and the controller's and the closure's bookkeeping (bind() named them); returns the result,
    // or the code of step() (the arrays then in last_qdot, last_q_next) for the Python step to go on.
    py::object run(const py::handle& q, double dt, bool was_inside, double t0,
                   const py::handle& controller);
    // Controller.step's usual case in one call: q is the controller's last q_next, dt None (its own)
    // or a positive float, the layout and the terms' settings as this plan has them, the base box
    // made for this dt; then run() (its result or its code; the step's start time in last_t0).
    // None where one of those does not hold: Controller.step then goes the whole way.
    py::object fast(const py::handle& q, const py::handle& dt, const py::handle& controller);
    double last_t0() const { return last_t0_; }
    long long parameters = -1;  // Prioritised.parameters when the settings were read (configure)
    bool last_continuing() const { return last_continuing_; }
    void bind(const py::dict& objects);
    py::object last_qdot() const { return last_qdot_; }
    py::object last_q_next() const { return last_q_next_; }
    // the settings the terms may change between steps: the tasks' gains, the closure's
    void configure(const py::list& gains, const py::dict& closure, const py::list& half_spaces,
                   const py::list& barriers, const py::list& criteria, double limit_gain) {
        size_t n_criteria = 0;
        for (const TaskTerm& t : s_.tasks) n_criteria += t.kind == JOINT_LIMITS;
        if (static_cast<size_t>(criteria.size()) != n_criteria) {
            throw std::invalid_argument("qpctrl._step: settings per joint-limit criterion");
        }
        if (s_.has_limits && limit_gain != s_.limit_gain) {
            s_.limit_gain = limit_gain;
            s_.limit_dt = -1.0;  // the scaled limits again at the next step
        }
        size_t c = 0;
        for (TaskTerm& t : s_.tasks) {
            if (t.kind != JOINT_LIMITS) continue;
            py::tuple d = criteria[c++].cast<py::tuple>();
            t.criterion.steep = d[0].cast<bool>();
            t.criterion.zone = d[1].cast<double>();
            t.criterion.max_step = d[2].cast<double>();
        }
        if (static_cast<size_t>(gains.size()) != s_.tasks.size() ||
            static_cast<size_t>(half_spaces.size()) != s_.half_spaces.size() ||
            static_cast<size_t>(barriers.size()) != s_.barriers.size()) {
            throw std::invalid_argument(
                "qpctrl._step: one gain per task, settings per half-space and per barrier");
        }
        for (size_t i = 0; i < s_.barriers.size(); ++i) {
            py::tuple d = barriers[i].cast<py::tuple>();
            s_.barriers[i].threshold = d[0].cast<double>();
            s_.barriers[i].gain = d[1].cast<double>();
        }
        for (size_t i = 0; i < s_.tasks.size(); ++i) s_.tasks[i].gain = gains[i].cast<double>();
        s_.closure_settings(closure);
        for (size_t i = 0; i < s_.half_spaces.size(); ++i) {
            HalfSpace& h = s_.half_spaces[i];
            py::dict d = half_spaces[i].cast<py::dict>();
            py::list normal = d["normal"];
            for (int k = 0; k < 3; ++k) h.normal[k] = normal[k].cast<double>();
            h.offset = d["offset"].cast<double>();
            h.gain = d["gain"].cast<double>();
            h.margin = d["margin"].cast<double>();
        }
    }
    int exitflag() const { return s_.exitflag; }
    int iterations() const { return s_.iterations; }
    double solve_time() const { return s_.solve_time; }
    double change2() const { return s_.change2; }
    py::object x() const { return x_; }
    // the kinematics of q alone (for tests): the frames' placements and Jacobians
    py::tuple kinematics(const py::handle& q, int frame);
    // where a step's time goes (bench/bench_step.py): the median ns of each part over `repeats`
    // steps from q (kinematics, the terms' rows and the box, the cost, the solve); it leaves the
    // QP as a step from q fills it
    py::dict phase_times(const py::handle& q, double dt, bool was_inside, int repeats);

  private:
    Step s_;
    // run()'s objects: the result class, the record, the QP's arena, the closure, the clock
    // (time.perf_counter), the field names (interned) and the constant values (not the controller,
    // which holds this object: it comes with each call)
    py::object result_cls_, record_, arena_, closure_, clock_, solver_name_, prioritised_,
        assembly_;
    py::object n_layout_key_, n_solver_revision_, n_revision_, n_parameters_, n_period_,
        n_base_dt_;
    double last_t0_ = 0.0;
    bool own_clock_ = false;  // fast(): the step's times from monotonic() (else from clock_)
    py::object solved_, soft_violated_, implementation_, empty_;
    bool drift_record_ = false;
    size_t arena_size_ = 0;
    const double* arena_data_ = nullptr;
    py::object last_qdot_, last_q_next_;
    bool last_continuing_ = false;
    py::object n_last_q_, n_inside_, n_last_, n_chain_q_, n_q_next_;
    py::object x_;  // a numpy view of the solver's x (owned by this object)
    // the result's fields written straight into its __slots__ (their byte offsets, in the order of
    // Field), the object made by the type's allocator: StepResult has neither __init__ nor __new__
    // of its own, so this is what calling the class does; empty when that does not hold (then
    // the class is called and each field set by name)
    enum Field { kRecord, kQ, kQdot, kStart, kDt, kStatus, kSoftened, kSolver, kIterations,
                 kSolveTime, kImplementation, kArena, kStepTime, kFields };
    std::vector<py::object> field_names_;
    std::vector<Py_ssize_t> slot_offsets_;
    py::object new_result() const;
  public:
    // whether results are made by writing their slots (else by calling the class, setting names)
    bool writes_slots() const { return !slot_offsets_.empty(); }
  private:
    void put(const py::object& result, Field field, const py::handle& value) const;
};

CompiledStep::CompiledStep(const py::dict& spec) {
    Step& s = s_;
    Tree& tr = s.tree;
    tr.build(spec["parents"], spec["idx_q"], spec["placements"], spec["axes"], spec["kinds"],
             spec["frames"]);
    if (tr.nq != spec["nq"].cast<int>()) throw std::invalid_argument("qpctrl._step: nq");
    s.nq = tr.nq;
    const int nq = s.nq;
    s.J_A.assign(6 * nq, 0.0);
    s.J_B.assign(6 * nq, 0.0);
    s.J_oa.assign(6 * nq, 0.0);
    s.J_ob.assign(6 * nq, 0.0);
    s.J_obj.assign(6 * nq, 0.0);
    // the QP
    py::dict qp = spec["qp"];
    s.H = view_item(qp, "H", 2);
    s.f = view_item(qp, "f", 1);
    s.rows = view_item(qp, "rows", 2);
    s.upper = view_item(qp, "upper", 1);
    s.lower = view_item(qp, "lower", 1);
    s.Js = view_item(qp, "Js", 2);
    s.vs = view_item(qp, "vs", 1);
    s.sw_rows = view_item(qp, "sw_rows", 2);
    s.Jw = view_item(qp, "Jw", 2);
    s.vw = view_item(qp, "vw", 1);
    s.neg_sw = view_item(qp, "neg_sw", 1);
    s.n = static_cast<int>(s.f.rows);
    s.n_in = spec["n_in"].cast<int>();
    s.n_eq = spec["n_eq"].cast<int>();
    s.m = s.n + s.n_in + s.n_eq;
    if (s.n < nq || s.rows.rows != s.n_in + s.n_eq || s.upper.rows != s.m || s.H.rows != s.n) {
        throw std::invalid_argument("qpctrl._step: the QP's arrays do not match its sizes");
    }
    s.sense.assign(s.m, 0);
    s.x.assign(s.n, 0.0);
    s.lam.assign(s.m, 0.0);
    if (spec.contains("daqp")) {
        py::tuple d = spec["daqp"];
        auto address = [&d](int i) { return reinterpret_cast<void*>(d[i].cast<uintptr_t>()); };
        s.daqp.allocate_settings = reinterpret_cast<void (*)(DAQPWorkspace*)>(address(0));
        s.daqp.setup = reinterpret_cast<int (*)(DAQPProblem*, DAQPWorkspace*, c_float*, int)>(address(1));
        s.daqp.update = reinterpret_cast<int (*)(int, DAQPWorkspace*, DAQPProblem*)>(address(2));
        s.daqp.solve = reinterpret_cast<void (*)(DAQPResult*, DAQPWorkspace*)>(address(3));
        s.daqp.free_workspace = reinterpret_cast<void (*)(DAQPWorkspace*)>(address(4));
        s.daqp.free_ldp = reinterpret_cast<void (*)(DAQPWorkspace*)>(address(5));
    }
    s.daqp.allocate_settings(&s.work);
    s.diff.assign(nq, 0.0);
    if (spec.contains("blas")) {
        py::tuple b = spec["blas"];
        s.blas.syrk = reinterpret_cast<Syrk>(b[0].cast<uintptr_t>());
        s.blas.gemv = reinterpret_cast<Gemv>(b[1].cast<uintptr_t>());
        s.blas.dot = reinterpret_cast<Dot>(b[2].cast<uintptr_t>());
        s.blas.gemm = reinterpret_cast<Gemm>(b[3].cast<uintptr_t>());
        s.blas.gesdd = reinterpret_cast<Gesdd>(b[4].cast<uintptr_t>());
    }
    // the object
    s.obj_needed = spec["object"].cast<bool>();
    if (s.obj_needed) {
        py::dict obj = spec["object_frame"];
        py::tuple ids = obj["frames"];
        s.fa_obj = ids[0].cast<int>();
        s.fb_obj = ids[1].cast<int>();
        s.obj_Ra = view_item(obj, "Ra", 1);
    }
    // the closure
    if (spec.contains("closure")) {
        py::dict c = spec["closure"];
        s.has_closure = true;
        s.closure_hard = c["hard"].cast<bool>();
        s.closure_settings(c);
        for (auto r : c["rows"].cast<py::list>()) s.closure_rows.push_back(r.cast<int>());
        s.closure_C = view_item(c, "C", 2);
        s.closure_b = view_item(c, "b", 1);
        s.closure_error = view_item(c, "error", 1);
        s.predicted = view_item(c, "predicted", 1);
        s.last_qdot = view_item(c, "last_qdot", 1);
    }
    for (auto item : spec["points"].cast<py::list>()) {
        py::dict d = item.cast<py::dict>();
        Point pt;
        pt.frame = d["frame"].cast<int>();
        pt.offset = view_item(d, "offset", 1);
        pt.J.assign(3 * nq, 0.0);
        pt.Jf.assign(6 * nq, 0.0);
        s.points.push_back(pt);
    }
    for (auto item : spec["half_spaces"].cast<py::list>()) {
        py::dict d = item.cast<py::dict>();
        HalfSpace h;
        h.point = d["point"].cast<int>();
        row_views(d, h.C, h.lower, h.upper);
        s.half_spaces.push_back(h);
    }
    for (auto item : spec["barriers"].cast<py::list>()) {
        py::dict d = item.cast<py::dict>();
        Barrier b;
        row_views(d, b.C, b.lower, b.upper);
        b.sigma = view_item(d, "sigma", 1);
        b.gradient = view_item(d, "gradient", 2);
        for (auto arm : d["arms"].cast<py::list>()) {
            py::tuple a = arm.cast<py::tuple>();
            BarrierRow r;
            r.side = a[0].cast<int>();
            for (auto c : a[1].cast<py::list>()) r.cols.push_back(c.cast<int>());
            r.m = static_cast<int64_t>(r.cols.size());
            r.k = std::min<int64_t>(6, r.m);
            if (r.m < 2) throw std::invalid_argument("qpctrl._step: a barrier's arm of < 2 joints");
            const size_t m = static_cast<size_t>(r.m), k = static_cast<size_t>(r.k);
            r.J.assign(6 * m, 0.0);
            r.A.assign(6 * m, 0.0);
            r.s.assign(k, 0.0);
            r.U.assign(6 * k, 0.0);
            r.VT.assign(k * m, 0.0);
            r.iwork.assign(8 * k, 0);
            for (auto* buffer : {&r.JK, &r.zK, &r.later, &r.earlier, &r.S, &r.T}) buffer->assign(3 * m, 0.0);
            r.K.assign(18, 0.0);
            r.g.assign(m, 0.0);
            if (s.blas.gesdd != nullptr) {  // numpy's workspace query (its size for every call)
                const char jobz = 'S';
                const int64_t rows = 6, ldvt = r.k, query = -1;
                int64_t info = 0;
                double size = 0.0;
                s.blas.gesdd(&jobz, &rows, &r.m, r.A.data(), &rows, r.s.data(), r.U.data(), &rows,
                             r.VT.data(), &ldvt, &size, &query, r.iwork.data(), &info);
                r.lwork = std::max<int64_t>(1, static_cast<int64_t>(size));
            }
            r.work.assign(static_cast<size_t>(r.lwork), 0.0);
            b.rows.push_back(std::move(r));
        }
        if (b.C.rows != static_cast<py::ssize_t>(b.rows.size()) || b.C.cols != nq) {
            throw std::invalid_argument("qpctrl._step: a barrier's rows do not match its arms");
        }
        s.barriers.push_back(std::move(b));
    }
    for (auto item : spec["tasks"].cast<py::list>()) {
        py::dict d = item.cast<py::dict>();
        TaskTerm t;
        t.kind = d["kind"].cast<int>();
        t.gain = d["gain"].cast<double>();
        t.J = view_item(d, "J", 2);
        t.v = view_item(d, "v", 1);
        t.error = view_item(d, "error", 1);
        if (t.kind == POINT_ON_PLANE) {
            t.plane = view_item(d, "plane", 1);
        } else if (t.kind == POSTURE) {
            t.target = view_item(d, "target", 1);
            for (auto i : d["index"].cast<py::list>()) t.index.push_back(i.cast<int>());
        } else if (t.kind == DAMPING) {
        } else if (t.kind == LINK_POINT) {
            t.target = view_item(d, "target", 1);
            t.target_velocity = view_item(d, "target_velocity", 1);
            t.point = d["point"].cast<int>();
            t.task = d["task"];
            t.has_target = d["has_target"].cast<bool>();
        } else if (t.kind == JOINT_LIMITS) {
            Criterion& c = t.criterion;
            c.lower = view_item(d, "lower", 1);
            c.upper = view_item(d, "upper", 1);
            c.middle = view_item(d, "middle", 1);
            c.span = view_item(d, "span", 1);
            c.scale = view_item(d, "scale", 1);
            c.bounded = view_item(d, "bounded", 1);
            c.Z = view_item(d, "Z", 1);
            c.steep = d["steep"].cast<bool>();
            c.zone = d["zone"].cast<double>();
            c.max_step = d["max_step"].cast<double>();
            c.g.assign(nq, 0.0);
            c.terms.assign(nq, 0.0);
        } else {
            t.target = view_item(d, "target", 1);
            t.target_velocity = view_item(d, "target_velocity", 1);
        }
        s.tasks.push_back(t);
    }
    for (auto item : spec["damping"].cast<py::list>()) {
        py::dict d = item.cast<py::dict>();
        Step::Damping dm;
        dm.error = view_item(d, "error", 1);
        dm.lm = d.contains("lm");
        if (dm.lm) dm.lm_weight = view_item(d, "lm", 1);
        dm.sr_scalar = d.contains("sr");
        if (dm.sr_scalar) {
            dm.sr = d["sr"].cast<double>();
        } else {
            dm.sr_weight = view_item(d, "sr_weight", 1);
        }
        dm.squares.assign(dm.error.rows, 0.0);
        s.damping.push_back(dm);
    }
    py::dict progress = spec["progress"];
    s.progress_state = view_item(progress, "state", 1);
    s.progress_qdot = view_item(progress, "qdot", 1);
    s.errors_buffer = view_item(progress, "errors", 1);
    if (s.progress_state.rows != 6 || s.progress_qdot.rows != nq) {
        throw std::invalid_argument("qpctrl._step: a progress state of 6 and a q̇ of nq expected");
    }
    s.progress_new.assign(nq, 0.0);
    s.progress_ones.assign(nq, 1.0);
    s.reversal_floor = progress["reversal_floor"].cast<double>();
    s.nu_memory = progress["nu_memory"].cast<double>();
    s.reversal_share = progress["reversal_share"].cast<double>();
    s.progress_rows = progress["rows"].cast<std::vector<int>>();
    s.progress_errors = progress["error_rows"].cast<std::vector<int>>();
    s.progress_w = progress["w"].cast<std::vector<double>>();
    s.progress_tag = progress["tag"].cast<double>();
    s.nu_max = progress["nu_max"].cast<double>();
    s.progress_floor = progress["floor"].cast<double>();
    s.energy_floor = progress["energy_floor"].cast<double>();
    const size_t pm = s.progress_rows.size();
    if (s.progress_errors.size() != pm || s.progress_w.size() != pm) {
        throw std::invalid_argument("qpctrl._step: progress rows, error rows and weights differ in length");
    }
    for (size_t r = 0; r < pm; ++r) {
        if (s.progress_rows[r] < 0 || s.progress_rows[r] >= s.Js.rows || s.progress_errors[r] < 0 ||
            s.progress_errors[r] >= s.errors_buffer.rows) {
            throw std::invalid_argument("qpctrl._step: a progress row out of range");
        }
    }
    s.progress_e.assign(pm, 0.0);
    s.progress_we.assign(pm, 0.0);
    s.progress_J.assign(pm * nq, 0.0);
    s.progress_Jq.assign(pm, 0.0);
    py::dict box = spec["box"];
    s.lb = view_item(box, "lb", 1);
    s.ub = view_item(box, "ub", 1);
    s.base_lb = view_item(box, "base_lb", 1);
    s.base_ub = view_item(box, "base_ub", 1);
    s.robot_lower = view_item(box, "robot_lower", 1);
    s.robot_upper = view_item(box, "robot_upper", 1);
    s.limited = box["limited"].cast<bool>();
    if (box.contains("q_lower")) {
        s.has_limits = true;
        s.q_lower = view_item(box, "q_lower", 1);
        s.q_upper = view_item(box, "q_upper", 1);
        s.limit_gain = box["gain"].cast<double>();
        s.k_lower.assign(nq, 0.0);
        s.k_upper.assign(nq, 0.0);
        s.k_span.assign(nq, 0.0);
    }
    // x as a numpy array over the solver's buffer (its owner: this object, through a capsule)
    py::module_ np = py::module_::import("numpy");
    x_ = np.attr("frombuffer")(py::memoryview::from_memory(s.x.data(), sizeof(double) * s.n, false),
                               np.attr("float64"));
}

int CompiledStep::step(const py::handle& q_obj, double dt, bool was_inside, bool continuing,
                       const py::handle& qdot_obj, const py::handle& q_next_obj) {
    const int nq = s_.nq;
    return step_at(in_array(q_obj, nq, "q"), dt, was_inside, continuing,
                   out_array(qdot_obj, nq, "qdot"), out_array(q_next_obj, nq, "q_next"));
}

int CompiledStep::step_at(const double* q, double dt, bool was_inside, bool continuing, double* qdot,
                          double* q_next) {
    Step& s = s_;
    const int nq = s.nq;
    s.kinematics(q);
    if (!s.fill(q, dt, was_inside, continuing)) svd_error();
    s.inside = was_inside;
    s.progress_state.data[4] = 0.0;  // (Controller.step: ν not judged yet this step)
    s.adapt(dt);
    s.cost();
    if (!s.solve()) return 1;
    if (s.needs_refinement()) return 2;
    const int code = s.finish(q, dt, qdot, q_next);
    if (code == 0) s.progress_step(qdot, dt);
    return code;
}

namespace {
inline void set(const py::handle& obj, const py::object& name, const py::handle& value) {
    if (PyObject_SetAttr(obj.ptr(), name.ptr(), value.ptr()) != 0) throw py::error_already_set();
}
}  // namespace

void CompiledStep::bind(const py::dict& o) {
    result_cls_ = o["result"];
    record_ = o["record"];
    arena_ = o["arena"];
    closure_ = o["closure"];
    clock_ = o["clock"];
    solver_name_ = o["solver"];
    View arena = view(arena_, "arena", 1);
    arena_data_ = arena.data;
    arena_size_ = static_cast<size_t>(arena.rows);
    solved_ = o["solved"];  // the statuses of daqp's flags 1 and 2 (qpctrl.control.solvers')
    soft_violated_ = o["soft_violated"];
    implementation_ = py::str("compiled");
    empty_ = py::tuple();
    auto name = [](const char* n) {
        PyObject* interned = PyUnicode_InternFromString(n);
        if (interned == nullptr) throw py::error_already_set();
        return py::reinterpret_steal<py::object>(interned);
    };
    field_names_.clear();  // the result's fields, in the order of Field
    for (const char* n : {"_record", "q", "qdot", "start", "dt", "status", "softened", "solver",
                          "iterations", "solve_time", "implementation", "_arena", "step_time"}) {
        field_names_.push_back(name(n));
    }
    n_last_q_ = name("_last_q");
    n_inside_ = name("_inside");
    n_last_ = name("last");
    n_chain_q_ = name("_chain_q");
    n_q_next_ = name("_q_next");
    prioritised_ = o["prioritised"];
    assembly_ = o["assembly"];
    n_layout_key_ = name("_layout_key");
    n_solver_revision_ = name("_solver_revision");
    n_revision_ = name("revision");
    n_parameters_ = name("parameters");
    n_period_ = name("dt");
    n_base_dt_ = name("_base_dt");
    slot_offsets_.clear();
    PyObject* cls = result_cls_.ptr();
    if (PyType_Check(cls)) {
        auto* type = reinterpret_cast<PyTypeObject*>(cls);
        const bool plain = type->tp_new == PyBaseObject_Type.tp_new &&
                           type->tp_init == PyBaseObject_Type.tp_init && type->tp_alloc != nullptr;
        for (int f = 0; plain && f < kFields; ++f) {
            PyObject* d = _PyType_Lookup(type, field_names_[f].ptr());  // (borrowed)
            if (d == nullptr || Py_TYPE(d) != &PyMemberDescr_Type) break;
            const PyMemberDef* m = reinterpret_cast<PyMemberDescrObject*>(d)->d_member;
            if (m->type != T_OBJECT_EX || (m->flags & READONLY) != 0) break;
            slot_offsets_.push_back(m->offset);
        }
        if (slot_offsets_.size() != static_cast<size_t>(kFields)) slot_offsets_.clear();
    }
}

py::object CompiledStep::new_result() const {
    if (slot_offsets_.empty()) return result_cls_();
    auto* type = reinterpret_cast<PyTypeObject*>(result_cls_.ptr());
    PyObject* obj = type->tp_alloc(type, 0);  // every slot NULL (unset)
    if (obj == nullptr) throw py::error_already_set();
    return py::reinterpret_steal<py::object>(obj);
}

void CompiledStep::put(const py::object& result, Field field, const py::handle& value) const {
    if (slot_offsets_.empty()) {
        set(result, field_names_[field], value);
        return;
    }
    auto** slot = reinterpret_cast<PyObject**>(reinterpret_cast<char*>(result.ptr()) +
                                               slot_offsets_[field]);
    Py_XSETREF(*slot, Py_NewRef(value.ptr()));
}

// time.perf_counter's clock (CLOCK_MONOTONIC on Linux, as std::chrono::steady_clock), in s, without
// a Python call: fast() times its steps with it (the Python step with time.perf_counter)
double monotonic() {
    return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// a new float64 vector of n (numpy's own constructor, without pybind11's shape vectors)
py::object new_vector(py::ssize_t n, double*& data) {
    auto& api = py::detail::npy_api::get();
    PyObject* descr = api.PyArray_DescrFromType_(py::detail::npy_api::NPY_DOUBLE_);
    if (descr == nullptr) throw py::error_already_set();
    Py_intptr_t dims[1] = {n};
    PyObject* a = api.PyArray_NewFromDescr_(api.PyArray_Type_, descr, 1, dims, nullptr, nullptr, 0,
                                            nullptr);  // (steals descr)
    if (a == nullptr) throw py::error_already_set();
    data = reinterpret_cast<double*>(py::detail::array_proxy(a)->data);
    return py::reinterpret_steal<py::object>(a);
}

// a Python int attribute as a long long (false if it is not an int)
bool int_attribute(const py::handle& obj, const py::object& name, long long& value) {
    py::object v = py::reinterpret_steal<py::object>(PyObject_GetAttr(obj.ptr(), name.ptr()));
    if (!v) throw py::error_already_set();
    if (!PyLong_CheckExact(v.ptr())) return false;
    value = PyLong_AsLongLong(v.ptr());
    if (value == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        return false;
    }
    return true;
}

py::object CompiledStep::fast(const py::handle& q, const py::handle& dt_obj,
                              const py::handle& controller) {
    const double t0 = monotonic();
    PyObject* c = controller.ptr();
    py::object last_q = py::reinterpret_steal<py::object>(PyObject_GetAttr(c, n_last_q_.ptr()));
    if (!last_q) throw py::error_already_set();
    if (last_q.ptr() != q.ptr() || q.is_none()) return py::none();  // the caller's q: checked in Python
    long long key = 0, revision = 0, solver_revision = 0, parameters_now = 0;
    if (!int_attribute(controller, n_layout_key_, key) ||
        !int_attribute(prioritised_, n_revision_, revision) ||
        !int_attribute(controller, n_solver_revision_, solver_revision) ||
        key != revision * 1000003 + solver_revision) {
        return py::none();  // a new layout is due
    }
    if (!int_attribute(prioritised_, n_parameters_, parameters_now) || parameters_now != parameters) {
        return py::none();  // a setting changed: the plan reads them again
    }
    py::object period;
    if (dt_obj.is_none()) {
        period = py::reinterpret_steal<py::object>(PyObject_GetAttr(c, n_period_.ptr()));
        if (!period) throw py::error_already_set();
    } else {
        period = py::reinterpret_borrow<py::object>(dt_obj);
    }
    if (!PyFloat_CheckExact(period.ptr())) return py::none();
    const double dt = PyFloat_AS_DOUBLE(period.ptr());
    if (!(std::isfinite(dt) && dt > 0.0)) return py::none();  // Python names the field
    py::object base = py::reinterpret_steal<py::object>(PyObject_GetAttr(assembly_.ptr(), n_base_dt_.ptr()));
    if (!base) throw py::error_already_set();
    if (!PyFloat_CheckExact(base.ptr()) || PyFloat_AS_DOUBLE(base.ptr()) != dt) return py::none();
    py::object inside = py::reinterpret_steal<py::object>(PyObject_GetAttr(c, n_inside_.ptr()));
    if (!inside) throw py::error_already_set();
    last_t0_ = t0;
    struct OwnClock {
        bool& flag;
        explicit OwnClock(bool& f) : flag(f) { flag = true; }
        ~OwnClock() { flag = false; }
    } own(own_clock_);
    return run(q, dt, inside.ptr() == Py_True, t0, controller);
}

py::object CompiledStep::run(const py::handle& q, double dt, bool was_inside, double t0,
                             const py::handle& controller_) {
    const py::ssize_t nq = s_.nq;
    const double* q_data = in_array(q, nq, "q");
    // the drift compensation goes on when q is the last step's q_next (LoopClosure.rows)
    bool continuing = false;
    if (s_.drift) {
        py::object last = py::reinterpret_steal<py::object>(PyObject_GetAttr(closure_.ptr(), n_q_next_.ptr()));
        if (!last) throw py::error_already_set();
        if (last.ptr() == q.ptr()) {
            continuing = true;
        } else if (!last.is_none()) {
            const double* l = in_array(last, nq, "closure._q_next");
            continuing = std::equal(l, l + nq, q_data);
        }
    }
    double* qdot_data = nullptr;
    double* q_next_data = nullptr;
    py::object qdot = new_vector(nq, qdot_data), q_next = new_vector(nq, q_next_data);
    const int code = step_at(q_data, dt, was_inside, continuing, qdot_data, q_next_data);
    last_continuing_ = continuing;
    if (code != 0) {
        last_qdot_ = qdot;
        last_q_next_ = q_next;
        return py::int_(code);
    }
    if (s_.drift) set(closure_, n_q_next_, q_next);  // LoopClosure.after_step's record
    set(controller_, n_chain_q_, q);  // the Python chain catches up only when read
    set(controller_, n_last_q_, q_next);
    set(controller_, n_inside_, py::bool_(s_.inside));
    py::object res = new_result();
    put(res, kRecord, record_);
    put(res, kQ, q_next);
    put(res, kQdot, qdot);
    put(res, kStart, q);
    put(res, kDt, py::float_(dt));
    put(res, kStatus, s_.exitflag == 1 ? solved_ : soft_violated_);  // (daqp's flags 1, 2)
    put(res, kSoftened, empty_);
    put(res, kSolver, solver_name_);
    put(res, kIterations, py::int_(s_.iterations));
    put(res, kSolveTime, py::float_(s_.solve_time));
    put(res, kImplementation, implementation_);
    double* snapshot_data = nullptr;
    py::object snapshot = new_vector(static_cast<py::ssize_t>(arena_size_), snapshot_data);
    std::memcpy(snapshot_data, arena_data_, sizeof(double) * arena_size_);
    put(res, kArena, snapshot);
    const double now = own_clock_ ? monotonic() : clock_().cast<double>();
    put(res, kStepTime, py::float_(now - t0));
    set(controller_, n_last_, res);
    return res;
}

int CompiledStep::resolve(const py::handle& q_obj, double dt, const py::handle& qdot_obj,
                          const py::handle& q_next_obj) {
    Step& s = s_;
    const int nq = s.nq;
    const int iterations = s.iterations;
    const double solve_time = s.solve_time;
    if (!s.solve()) {
        s.iterations += iterations;
        return 1;
    }
    s.iterations += iterations;
    s.solve_time += solve_time;
    s.refined = true;
    return s.finish(in_array(q_obj, nq, "q"), dt, out_array(qdot_obj, nq, "qdot"),
                    out_array(q_next_obj, nq, "q_next"));
}

py::tuple CompiledStep::kinematics(const py::handle& q_obj, int frame) {
    Step& s = s_;
    const int nq = s.nq;
    if (frame < 0 || frame >= static_cast<int>(s.tree.frames.size())) {
        throw std::invalid_argument("qpctrl._step: no such frame");
    }
    s.tree.update(in_array(q_obj, nq, "q"));
    py::list R, p, J;
    std::vector<double> Jf(6 * nq);
    s.tree.jacobian(frame, Jf.data(), nq);
    for (int i = 0; i < 9; ++i) R.append(s.tree.foR[9 * frame + i]);
    for (int i = 0; i < 3; ++i) p.append(s.tree.fop[3 * frame + i]);
    for (double v : Jf) J.append(v);
    return py::make_tuple(R, p, J);
}

py::dict CompiledStep::phase_times(const py::handle& q_obj, double dt, bool was_inside, int repeats) {
    Step& s = s_;
    const double* q = in_array(q_obj, s.nq, "q");
    using clock = std::chrono::steady_clock;
    std::vector<double> kin, terms, cost, solve;
    auto ns = [](clock::time_point a, clock::time_point b) {
        return std::chrono::duration<double, std::nano>(b - a).count();
    };
    for (int k = 0; k < repeats; ++k) {
        const auto t0 = clock::now();
        s.kinematics(q);
        const auto t1 = clock::now();
        if (!s.fill(q, dt, was_inside, false)) svd_error();
        const auto t2 = clock::now();
        s.cost();
        const auto t3 = clock::now();
        s.solve_untimed();
        const auto t4 = clock::now();
        kin.push_back(ns(t0, t1));
        terms.push_back(ns(t1, t2));
        cost.push_back(ns(t2, t3));
        solve.push_back(ns(t3, t4));
    }
    auto median = [](std::vector<double>& v) {
        std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
        return v[v.size() / 2];
    };
    py::dict out;
    out["kinematics"] = median(kin);
    out["terms"] = median(terms);
    out["cost"] = median(cost);
    out["solve"] = median(solve);
    return out;
}

namespace {
// CompiledStep.fast as a METH_FASTCALL function: the call pybind11's dispatch makes (its argument
// casters, its overload record) costs some 140 ns of the usual step; this one is CPython's own
// vectorcall. Its self is a capsule holding the CompiledStep and, as its context, a reference to
// the Python object that owns it (released with the capsule).
constexpr const char* kFastCapsule = "qpctrl._step.CompiledStep.fast";

PyObject* fast_call(PyObject* self, PyObject* const* args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_Format(PyExc_TypeError, "fast(q, dt, controller) takes 3 arguments, got %zd", nargs);
        return nullptr;
    }
    auto* core = static_cast<CompiledStep*>(PyCapsule_GetPointer(self, kFastCapsule));
    if (core == nullptr) return nullptr;
    try {
        return core->fast(args[0], args[1], args[2]).release().ptr();
    } catch (py::error_already_set& e) {
        e.restore();
    } catch (...) {
        py::detail::try_translate_exceptions();  // as pybind11 does for a bound method
    }
    return nullptr;
}

PyMethodDef fast_def = {"fast", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)()>(fast_call)),
                        METH_FASTCALL,
                        "fast(q, dt, controller): CompiledStep.fast, called through vectorcall"};

void release_owner(PyObject* capsule) {
    Py_XDECREF(static_cast<PyObject*>(PyCapsule_GetContext(capsule)));
}

py::object fast_entry(const py::object& owner) {
    auto* core = owner.cast<CompiledStep*>();
    PyObject* capsule = PyCapsule_New(core, kFastCapsule, release_owner);
    if (capsule == nullptr) throw py::error_already_set();
    if (PyCapsule_SetContext(capsule, Py_NewRef(owner.ptr())) != 0) {
        Py_DECREF(owner.ptr());
        Py_DECREF(capsule);
        throw py::error_already_set();
    }
    PyObject* function = PyCFunction_New(&fast_def, capsule);  // (holds the capsule)
    Py_DECREF(capsule);
    if (function == nullptr) throw py::error_already_set();
    return py::reinterpret_steal<py::object>(function);
}
}  // namespace

PYBIND11_MODULE(_step, m) {
    m.doc() = "qpctrl's compiled control step (see qpctrl.control.compiled)";
    py::class_<CompiledStep>(m, "CompiledStep")
        .def(py::init<const py::dict&>())
        .def("step", &CompiledStep::step)
        .def("run", &CompiledStep::run)
        .def("fast", &CompiledStep::fast)
        .def("fast_entry", &fast_entry)
        .def_property_readonly("writes_slots", &CompiledStep::writes_slots)
        .def_property_readonly("last_t0", &CompiledStep::last_t0)
        .def_readwrite("parameters", &CompiledStep::parameters)
        .def("bind", &CompiledStep::bind)
        .def_property_readonly("last_qdot", &CompiledStep::last_qdot)
        .def_property_readonly("last_q_next", &CompiledStep::last_q_next)
        .def_property_readonly("last_continuing", &CompiledStep::last_continuing)
        .def("resolve", &CompiledStep::resolve)
        .def("configure", &CompiledStep::configure)
        .def("kinematics", &CompiledStep::kinematics)
        .def("phase_times", &CompiledStep::phase_times)
        .def_property_readonly("exitflag", &CompiledStep::exitflag)
        .def_property_readonly("iterations", &CompiledStep::iterations)
        .def_property_readonly("solve_time", &CompiledStep::solve_time)
        .def_property_readonly("change2", &CompiledStep::change2)
        .def_property_readonly("x", &CompiledStep::x);
}
