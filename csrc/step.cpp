// qpctrl's compiled control step (qpctrl._step): the Python step of qpctrl.control.Controller for
// the built-in terms, in one call.
//
// The Python side (qpctrl/control/compiled.py) lays the QP out (qpctrl.control.assembly.Assembly:
// every array, block and weight) and hands this module the model's joints and the addresses of
// those arrays once; each step then runs here without a Python call:
//
//   kinematics  pinocchio's computeJointJacobians, updateFramePlacements and getFrameJacobian
//               (LOCAL_WORLD_ALIGNED) on the model rebuilt here (revolute and prismatic joints);
//   terms       the loop closure J_c q̇ = −(gain/dt) e_c (+ the measured drift; 000 eq. 7, 14),
//               the object point (eq. 38-39), point on plane (eq. 35-37) and pose (eq. 30) tasks,
//               hard or soft, the joint-limit criterion Z (§5.2), the posture, damping,
//               link-point and link-orientation tasks, the half-space rows and the singularity
//               barrier's σ_min rows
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
//
// The handoff is typed: the model, the layout and each term come as records (the classes bound at
// the end of this file: _step.Model, _step.Layout, _step.ObjectPointTask, _step.HalfSpaceRows, ...),
// each built by the term's own module (its `compiled(ctx)` method), with typed fields (pybind11
// checks a field's type when it is set) and numpy arrays shared with the Python step (checked here:
// float64, rows contiguous, the size the term needs, the message naming the record and the field).
// Nothing is read from a dict by key or from a Python attribute by name: what a step reads and leaves
// of the controller is its typed _step.StepState, of the closure its _step.ClosureMemory, the
// counters of Prioritised come as fast()'s arguments and the result's slots as their descriptors
// (tests/test_compiled.py checks this source for named reads). A new kind of task adds its
// record (a struct deriving TaskRecord, bound below), its case in TaskKind and its kernel in
// Step::fill_task (the link orientation task is the example: LinkOrientationRecord,
// Step::fill_orientation).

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

#include "common.hpp"  // the arrays shared with Python, the model record and its pinocchio model

using namespace qpctrl_step;  // NOLINT (this file is the module)

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <optional>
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

// -- the typed records the Python side hands over (see the file's head) -------------------------------

// _step.Damping: one soft task's damping μ (qpctrl.control.assembly.Assembly.damping_terms)
struct DampingRecord {
    py::array error;                   // the task's error (a view of the layout's)
    std::optional<py::array> lm;       // lm_damping · W, or None
    double sr = 0.0;                   // sr_damping · w (one weight on every row) ...
    std::optional<py::array> sr_weight;  // ... or, when given, sr_damping² w_max W
};

// _step.Layout: the QP's arrays (qpctrl.control.qp.QP and the Assembly's), the boxes, the soft tasks'
// damping and adaptive damping, and the addresses of numpy's BLAS and daqp's functions (empty: none)
struct LayoutRecord {
    int n_in = 0, n_eq = 0;
    py::array H, f, rows, upper, lower, Js, vs, sw_rows, Jw, vw, neg_sw;
    py::array lb, ub, base_lb, base_ub, robot_lower, robot_upper;
    bool limited = false;  // position limits and a QP backend (the integration's clip)
    std::vector<DampingRecord> damping;
    py::array progress_state, progress_qdot, errors;
    std::vector<int> progress_rows, progress_error_rows;
    std::vector<double> progress_w;
    double progress_tag = -1.0, nu_max = 1e6, progress_floor = 1e-6, energy_floor = 0.0,
           reversal_floor = 0.0, nu_memory = 1.0, reversal_share = 0.01;
    std::vector<uint64_t> blas, daqp;
};

// _step.ObjectFrame: the held object's two frames (indices among the model's frames of interest)
// and its orientation in frame A (qpctrl.kinematics.ObjectFrame)
struct ObjectFrameRecord {
    int frame_a = -1, frame_b = -1;
    py::array Ra;
};

// _step.LinkPoint: a point fixed on a link (qpctrl.kinematics.LinkPoint): its frame, its offset
struct LinkPointRecord {
    int frame = -1;
    py::array offset;
};

// _step.Term: the base of every term's record
struct TermRecord {
    virtual ~TermRecord() = default;
};

// _step.TaskRows: what every task's record holds (compiled.Plan sets it from the layout): its
// block of rows J (of A or Js), its v*, its error, its gain
struct TaskRecord : TermRecord {
    py::array J, v, error;
    double gain = 1.0;
    virtual int kind() const = 0;
    virtual const char* name() const = 0;
};

enum TaskKind {
    OBJECT_POINT = 0,
    POINT_ON_PLANE = 1,
    OBJECT_POSE = 2,
    JOINT_LIMITS = 3,
    POSTURE = 4,
    DAMPING = 5,
    LINK_POINT = 6,
    LINK_ORIENTATION = 7
};

// _step.ObjectPointTask (tasks/cooperative.py): p_ref (3), its velocity (3)
struct ObjectPointRecord : TaskRecord {
    py::array target, target_velocity;
    int kind() const override { return OBJECT_POINT; }
    const char* name() const override { return "ObjectPointTask"; }
};

// _step.PointOnPlaneTask: [u; u̇; d; ḋ] (8)
struct PlaneRecord : TaskRecord {
    py::array plane;
    int kind() const override { return POINT_ON_PLANE; }
    const char* name() const override { return "PointOnPlaneTask"; }
};

// _step.ObjectPoseTask: [p_ref; R_ref column by column] (12), its twist (6)
struct PoseRecord : TaskRecord {
    py::array target, target_velocity;
    int kind() const override { return OBJECT_POSE; }
    const char* name() const override { return "ObjectPoseTask"; }
};

// _step.JointLimitCriterion (tasks/joints.py): its arrays per joint and its settings
struct CriterionRecord : TaskRecord {
    py::array lower, upper, middle, span, scale, bounded, Z;
    bool steep = true;
    double zone = 0.2, max_step = 0.01;
    int kind() const override { return JOINT_LIMITS; }
    const char* name() const override { return "JointLimitCriterion"; }
};

// _step.PostureTask: q_ref of its joints, their indices
struct PostureRecord : TaskRecord {
    py::array target;
    std::vector<int> index;
    int kind() const override { return POSTURE; }
    const char* name() const override { return "PostureTask"; }
};

// _step.DampingTask: J = I, v* = 0
struct DampingTaskRecord : TaskRecord {
    int kind() const override { return DAMPING; }
    const char* name() const override { return "DampingTask"; }
};

// _step.LinkPointTask (tasks/link_point.py): its point (an index of the step's link points), p_ref,
// its velocity, and `held` (1): 1 once it has a target (0: the step seeds it where the point is)
struct LinkPointTaskRecord : TaskRecord {
    int point = -1;
    py::array target, target_velocity, held;
    int kind() const override { return LINK_POINT; }
    const char* name() const override { return "LinkPointTask"; }
};

// _step.LinkOrientationTask (tasks/link_orientation.py): its frame (an index of the model's frames
// of interest), the whole orientation's R_ref (3 × 3, row-major) or the alignment's link axis â
// (3), direction d (3) and basis B (2 × 3), and the target's ω_ff (3)
struct LinkOrientationRecord : TaskRecord {
    int frame = -1;
    bool aligned = false;
    py::array R_ref, link_axis, direction, basis, target_velocity;
    int kind() const override { return LINK_ORIENTATION; }
    const char* name() const override { return "LinkOrientationTask"; }
};

// _step.ClosureRecord (constraints/closure.py): the loop's rows and their arrays, its settings
struct ClosureRecord : TermRecord {
    bool hard = true;
    std::vector<int> rows;  // which of the 6 rows of e_c (robot.loop_rows)
    py::array C, b, error, predicted, last_qdot;
    bool drift_compensation = true;
    double gain = 1.0, jump = 0.05, check_step2 = 1e-4, check_change = 2.5e-6;
    int max_corrections = 6;
};

// _step.HalfSpaceRows (constraints/half_space.py): its point, its row of C and bounds, n, d, gain, margin
struct HalfSpaceRecord : TermRecord {
    int point = -1;
    py::array C, lower, upper;
    std::vector<double> normal{0.0, 0.0, 1.0};
    double offset = 0.0, gain = 1.0, margin = 0.0;
};

// _step.BarrierRows (constraints/singularity.py): per row the side (0: J_A, 1: J_B) and the arm's
// columns, its rows of C and bounds, its record (sigma, gradient), its settings
struct BarrierRecord : TermRecord {
    std::vector<int> sides;
    std::vector<std::vector<int>> columns;
    py::array C, lower, upper, sigma, gradient;
    double threshold = 0.02, gain = 0.1;
};

// _step.PositionLimits (constraints/limits.py JointPositionLimits): the box the step makes
struct PositionLimitsRecord : TermRecord {
    py::array lower, upper;
    double gain = 1.0;
};

// _step.ConstantBox (constraints/limits.py VelocityLimits): folded into the layout's base box
struct ConstantBoxRecord : TermRecord {};

// _step.StepState: a controller's step state (qpctrl.control.controller.Controller), its own,
// read and written in place by fast() and run() and by the Python step: the q the last step produced
// (None: none, or a q of the caller's, checked in Python), the q the Python chain has yet to be
// updated to (None: up to date), the last StepResult, whether that q was inside its position
// limits, the key of the layout the controller has (Prioritised.revision * 1000003 + its solver's
// revision; -1: a new layout is due), its solver's revision and its period dt (s)
struct StepState {
    py::object last_q = py::none(), chain_q = py::none(), last = py::none();
    bool inside = false;
    long long layout_key = -1, solver_revision = 0;
    double period = 0.01;
};

// _step.ClosureMemory: what the loop closure (constraints/closure.py LoopClosure) keeps of the
// last step for its drift compensation: the q it produced (None: none), read and written in place
struct ClosureMemory {
    py::object q_next = py::none();
};

// _step.Binding: what a finished step hands back to Python, typed: the result class (StepResult)
// and its slots' descriptors (fields, in the order of CompiledStep::Field), the layout's record and
// arena, the closure's memory, the clock, the solver's name, daqp's statuses, the controller's step
// state and the dt the layout's base box was made for (Assembly.box_dt, an array of one, in place)
struct BindingRecord {
    py::object result, record, clock, solved, soft_violated, state, memory;
    py::list fields;
    py::array arena, box_dt;
    std::string solver;
};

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

    // C = A B for A (m × k) and B (k × n) with contiguous rows (row strides lda, ldb) into C (row
    // stride ldc): numpy's matmul of C-contiguous matrices (dgemm, neither transposed)
    void matmul(int64_t m, int64_t n, int64_t k, const double* A, int64_t lda, const double* B,
                int64_t ldb, double* C, int64_t ldc) const {
        if (gemm != nullptr) {
            gemm(ROW_MAJOR, NO_TRANS, NO_TRANS, m, n, k, 1.0, A, lda, B, ldb, 0.0, C, ldc);
            return;
        }
        for (int64_t i = 0; i < m; ++i) {
            for (int64_t j = 0; j < n; ++j) {
                double acc = 0.0;
                for (int64_t r = 0; r < k; ++r) acc += A[i * lda + r] * B[r * ldb + j];
                C[i * ldc + j] = acc;
            }
        }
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
// The model is rebuilt here from the Python model's joints (revolute or prismatic, along x, y, z or an
// axis) and
// their placements, with only the frames the terms read; the algorithms are the ones pinocchio's Python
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

    void build(const ModelRecord& m) {
        njoints = static_cast<int>(m.parents.size());
        build_model(m, model, frames);
        nq = model.nq;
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
    View held;               // link point: 1 once it has a target (the Python task's flag, in place)
    // link orientation: its frame (of Tree::frames), R_ref (row-major) or â, d and B (2 × 3), its
    // frame's Jacobian (6 × nq) and v_ff in the rows' axes
    int frame = -1;
    bool aligned = false;
    View R_ref, link_axis, direction, basis;
    std::vector<double> Jf, ff;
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
    void closure_settings(const ClosureRecord& c) {
        drift = c.drift_compensation;
        closure_gain = c.gain;
        jump = c.jump;
        check_step2 = c.check_step2;
        check_change = c.check_change;
        max_corrections = c.max_corrections;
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
            // (the task's own flag, read in place: set_target, or another layout's step, sets it)
            if (t.held[0] == 0.0) {  // hold where the point is when first used
                for (int i = 0; i < 3; ++i) t.target[i] = pt.p[i];
                t.held[0] = 1.0;
            }
            for (int i = 0; i < 3; ++i) {
                e[i] = t.target[i] - pt.p[i];
                std::memcpy(&t.J(i, 0), &pt.J[i * nq], sizeof(double) * nq);
                t.v[i] = e[i] * k + t.target_velocity[i];
            }
        } else if (t.kind == LINK_ORIENTATION) {
            fill_orientation(t, k);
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

    // LinkOrientationTask.fill (tasks/link_orientation.py, its docstring's equations), its numpy
    // operations in its order: the whole orientation e = R log₃(Rᵀ R_ref), J = ⁰J_ω, v_ff = ω_ff;
    // the alignment e = B f s (s = a × d, f = θ / sin θ), J = B [f (c I − a dᵀ) + k s sᵀ] ⁰J_ω
    // (near the antipode B ⁰J_ω), v_ff = B ω_ff; then v* = e gain/dt + v_ff
    static constexpr double kAntipode = 1e-3;     // link_orientation.ANTIPODE
    static constexpr double kLostAxis = 1e-9;     // link_orientation.LOST_AXIS
    static constexpr double kSmallAngle = 1e-3;   // link_orientation.SMALL_ANGLE
    void fill_orientation(TaskTerm& t, double k) {
        double* e = t.error.data;
        double* Jf = t.Jf.data();
        tree.jacobian(t.frame, Jf, nq);
        const double* Jw = Jf + 3 * nq;            // ⁰J_ω, row-major 3 × nq
        const double* R = tree.rotation(t.frame);  // pinocchio's, column-major
        double* ff = t.ff.data();
        int dim = 3;
        if (!t.aligned) {
            double RtR[9], w[3];
            blas.mul33(NO_TRANS, NO_TRANS, R, t.R_ref.data, RtR);  // R.T @ R_ref
            log3(RtR, w);
            blas.col_major_times(R, w, e);  // R @ w
            for (int i = 0; i < 3; ++i) {
                std::memcpy(&t.J(i, 0), Jw + i * nq, sizeof(double) * nq);
                ff[i] = t.target_velocity[i];
            }
        } else {
            dim = 2;
            const double* B = t.basis.data;
            const double* d = t.direction.data;
            double a[3], s[3], x[3];
            blas.col_major_times(R, t.link_axis.data, a);  // a = R â
            s[0] = a[1] * d[2] - a[2] * d[1];  // np.cross(a, d)
            s[1] = a[2] * d[0] - a[0] * d[2];
            s[2] = a[0] * d[1] - a[1] * d[0];
            const double c = blas.ddot(3, a, d);
            const double sine = std::sqrt(blas.ddot(3, s, s));  // np.linalg.norm(s)
            const double theta = std::atan2(sine, c);
            if (c < 0.0 && sine < kAntipode) {  // near opposite the target: the turn's rows
                if (sine > kLostAxis) {
                    const double scale = theta / sine;
                    for (int i = 0; i < 3; ++i) x[i] = scale * s[i];
                    blas.rows_times(2, 3, B, 3, x, e);
                } else {  // (u lost in rounding: the turn about b₁)
                    e[0] = theta;
                    e[1] = 0.0;
                }
                blas.matmul(2, nq, 3, B, 3, Jw, nq, &t.J(0, 0), t.J.stride);
            } else {
                double f, kk;
                if (theta < kSmallAngle) {
                    f = 1.0 + theta * theta / 6.0;
                    kk = 1.0 / 3.0 + 2.0 * theta * theta / 15.0;
                } else {
                    f = theta / sine;
                    kk = (1.0 - c * f) / (sine * sine);
                }
                for (int i = 0; i < 3; ++i) x[i] = f * s[i];
                blas.rows_times(2, 3, B, 3, x, e);
                double M[9], BM[6];  // f (c I − a dᵀ) + k s sᵀ, as numpy forms it
                for (int i = 0; i < 3; ++i) {
                    for (int j = 0; j < 3; ++j) {
                        const double cI = c * (i == j ? 1.0 : 0.0);
                        const double left = f * (cI - a[i] * d[j]);
                        M[3 * i + j] = left + kk * (s[i] * s[j]);
                    }
                }
                blas.matmul(2, 3, 3, B, 3, M, 3, BM, 3);  // B @ M
                blas.matmul(2, nq, 3, BM, 3, Jw, nq, &t.J(0, 0), t.J.stride);
            }
            blas.rows_times(2, 3, B, 3, t.target_velocity.data, ff);  // B @ ω_ff
        }
        for (int i = 0; i < dim; ++i) t.v[i] = e[i] * k + ff[i];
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
                if (!std::isfinite(k_span[i])) {  // a continuous joint: no position limit
                    l[i] = base_lb[i];
                    u[i] = base_ub[i];
                    continue;
                }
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


}  // namespace

class CompiledStep {
  public:
    // the step of one layout: the model, the layout's arrays, the object frame (None without an
    // object task), the link points and the terms' records (tasks, the closure, half-spaces,
    // barriers, the position limits, constant boxes; each of them a _step record)
    CompiledStep(const ModelRecord& model, const LayoutRecord& layout, const ObjectFrameRecord* object,
                 const std::vector<LinkPointRecord>& points, const py::list& terms);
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
    // and the bookkeeping of the controller's step state and of the closure's memory (bind() gave
    // them); returns the result, or the code of step() (the arrays then in last_qdot, last_q_next)
    // for the Python step to go on.
    py::object run(const py::handle& q, double dt, bool was_inside, double t0);
    // Controller.step's usual case in one call: q is the step state's last q, dt None (its period)
    // or a positive float, the layout as the state's key has it for this revision (Prioritised's
    // revision, an int) and the terms' settings as this plan read them (Prioritised's parameters),
    // the base box made for this dt; then run() (its result or its code; the step's start time in
    // last_t0). None where one of those does not hold: Controller.step then goes the whole way.
    py::object fast(const py::handle& q, const py::handle& dt, const py::handle& revision,
                    const py::handle& parameters);
    double last_t0() const { return last_t0_; }
    long long parameters = -1;  // Prioritised.parameters when the settings were read (configure)
    bool last_continuing() const { return last_continuing_; }
    void bind(const BindingRecord& objects);
    py::object last_qdot() const { return last_qdot_; }
    py::object last_q_next() const { return last_q_next_; }
    // the settings the terms may change between steps (the tasks' gains, the criteria's, the
    // closure's, the half-spaces', the barriers', the position limits' gain), read from records of
    // the same terms in the same order as the constructor's (their arrays are not read again)
    void configure(const py::list& terms);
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
    // run()'s objects: the result class, the record, the QP's arena, the clock (time.perf_counter),
    // the constant values, the controller's step state, the closure's memory (both typed, held) and
    // the dt of the layout's base box (Assembly.box_dt's data)
    py::object result_cls_, record_, arena_, clock_, solver_name_, state_obj_, memory_obj_,
        box_dt_obj_;
    StepState* state_ = nullptr;
    ClosureMemory* memory_ = nullptr;
    const double* box_dt_ = nullptr;
    double last_t0_ = 0.0;
    bool own_clock_ = false;  // fast(): the step's times from monotonic() (else from clock_)
    py::object solved_, soft_violated_, implementation_, empty_;
    bool drift_record_ = false;
    size_t arena_size_ = 0;
    const double* arena_data_ = nullptr;
    py::object last_qdot_, last_q_next_;
    bool last_continuing_ = false;
    py::object x_;  // a numpy view of the solver's x (owned by this object)
    // the result's fields written straight into its __slots__ (their byte offsets, from the slots'
    // descriptors Binding.fields hands over, in the order of Field), the object made by the type's
    // allocator: StepResult has neither __init__ nor __new__ of its own, so this is what calling the
    // class does; empty when that does not hold (then the class is called and each field set
    // through its descriptor)
    enum Field { kRecord, kQ, kQdot, kStart, kDt, kStatus, kSoftened, kSolver, kIterations,
                 kSolveTime, kImplementation, kArena, kStepTime, kFields };
    std::vector<py::object> field_descriptors_;
    std::vector<Py_ssize_t> slot_offsets_;
    py::object new_result() const;
  public:
    // whether results are made by writing their slots (else by calling the class, setting names)
    bool writes_slots() const { return !slot_offsets_.empty(); }
  private:
    void put(const py::object& result, Field field, const py::handle& value) const;
};

namespace {
// the frame index of a record, checked against the model's frames of interest
int frame_index(int frame, const Tree& tree, const char* what) {
    if (frame < 0 || frame >= static_cast<int>(tree.frames.size())) {
        throw std::invalid_argument(std::string("qpctrl._step: ") + what + ": no frame " +
                                    std::to_string(frame) + " among the model's " +
                                    std::to_string(tree.frames.size()) + " frames of interest");
    }
    return frame;
}

// a task's record into its term (the arrays checked: their sizes the task's)
TaskTerm task_term(const TaskRecord& r, const Step& s) {
    const int nq = s.nq;
    const char* name = r.name();
    TaskTerm t;
    t.kind = r.kind();
    t.gain = r.gain;
    t.J = field(r.J, name, "J", 2, -1, nq);
    const py::ssize_t m = t.J.rows;
    t.v = field(r.v, name, "v", 1, m);
    t.error = field(r.error, name, "error", 1, m);
    switch (t.kind) {
        case OBJECT_POINT: {
            const auto& p = static_cast<const ObjectPointRecord&>(r);
            t.target = field(p.target, name, "target", 1, 3);
            t.target_velocity = field(p.target_velocity, name, "target_velocity", 1, 3);
            break;
        }
        case POINT_ON_PLANE:
            t.plane = field(static_cast<const PlaneRecord&>(r).plane, name, "plane", 1, 8);
            break;
        case OBJECT_POSE: {
            const auto& p = static_cast<const PoseRecord&>(r);
            t.target = field(p.target, name, "target", 1, 12);
            t.target_velocity = field(p.target_velocity, name, "target_velocity", 1, 6);
            break;
        }
        case POSTURE: {
            const auto& p = static_cast<const PostureRecord&>(r);
            t.target = field(p.target, name, "target", 1, m);
            t.index = p.index;
            if (static_cast<py::ssize_t>(t.index.size()) != m) {
                throw std::invalid_argument("qpctrl._step: PostureTask.index: one joint per row");
            }
            for (int i : t.index) {
                if (i < 0 || i >= nq) throw std::invalid_argument("qpctrl._step: PostureTask.index: no joint " + std::to_string(i));
            }
            break;
        }
        case DAMPING:
            break;
        case LINK_POINT: {
            const auto& p = static_cast<const LinkPointTaskRecord&>(r);
            t.target = field(p.target, name, "target", 1, 3);
            t.target_velocity = field(p.target_velocity, name, "target_velocity", 1, 3);
            t.held = field(p.held, name, "held", 1, 1);
            if (p.point < 0 || p.point >= static_cast<int>(s.points.size())) {
                throw std::invalid_argument("qpctrl._step: LinkPointTask.point: no link point " +
                                            std::to_string(p.point));
            }
            t.point = p.point;
            break;
        }
        case LINK_ORIENTATION: {
            const auto& p = static_cast<const LinkOrientationRecord&>(r);
            t.frame = frame_index(p.frame, s.tree, "LinkOrientationTask.frame");
            t.aligned = p.aligned;
            if (m != (t.aligned ? 2 : 3)) {
                throw std::invalid_argument("qpctrl._step: LinkOrientationTask: 3 rows (the whole "
                                            "orientation) or 2 (aligned), got " + std::to_string(m));
            }
            t.target_velocity = field(p.target_velocity, name, "target_velocity", 1, 3);
            if (t.aligned) {
                t.link_axis = field(p.link_axis, name, "link_axis", 1, 3);
                t.direction = field(p.direction, name, "direction", 1, 3);
                t.basis = field(p.basis, name, "basis", 2, 2, 3);
                if (t.basis.stride != 3) throw std::invalid_argument("qpctrl._step: LinkOrientationTask.basis: C-contiguous");
            } else {
                t.R_ref = field(p.R_ref, name, "R_ref", 2, 3, 3);
                if (t.R_ref.stride != 3) throw std::invalid_argument("qpctrl._step: LinkOrientationTask.R_ref: C-contiguous");
            }
            t.Jf.assign(6 * nq, 0.0);
            t.ff.assign(3, 0.0);
            break;
        }
        case JOINT_LIMITS: {
            const auto& p = static_cast<const CriterionRecord&>(r);
            Criterion& c = t.criterion;
            c.lower = field(p.lower, name, "lower", 1, nq);
            c.upper = field(p.upper, name, "upper", 1, nq);
            c.middle = field(p.middle, name, "middle", 1, nq);
            c.span = field(p.span, name, "span", 1, nq);
            c.scale = field(p.scale, name, "scale", 1, nq);
            c.bounded = field(p.bounded, name, "bounded", 1, nq);
            c.Z = field(p.Z, name, "Z", 1, nq);
            c.steep = p.steep;
            c.zone = p.zone;
            c.max_step = p.max_step;
            c.g.assign(nq, 0.0);
            c.terms.assign(nq, 0.0);
            if (m != nq) throw std::invalid_argument("qpctrl._step: JointLimitCriterion: one row per joint");
            break;
        }
        default:
            throw std::invalid_argument(std::string("qpctrl._step: ") + name + ": unknown task kind");
    }
    if ((t.kind == DAMPING) && m != nq) {
        throw std::invalid_argument("qpctrl._step: DampingTask: one row per joint");
    }
    return t;
}

Barrier barrier_term(const BarrierRecord& d, const Step& s) {
    const int nq = s.nq;
    const char* name = "BarrierRows";
    Barrier b;
    const py::ssize_t dim = static_cast<py::ssize_t>(d.sides.size());
    if (d.columns.size() != d.sides.size()) {
        throw std::invalid_argument("qpctrl._step: BarrierRows: one side and one list of columns per row");
    }
    b.C = field(d.C, name, "C", 2, dim, nq);
    b.lower = field(d.lower, name, "lower", 1, dim);
    b.upper = field(d.upper, name, "upper", 1, dim);
    b.sigma = field(d.sigma, name, "sigma", 1, dim);
    b.gradient = field(d.gradient, name, "gradient", 2, dim, nq);
    b.threshold = d.threshold;
    b.gain = d.gain;
    for (size_t k = 0; k < d.sides.size(); ++k) {
        BarrierRow r;
        r.side = d.sides[k];
        if (r.side != 0 && r.side != 1) throw std::invalid_argument("qpctrl._step: BarrierRows.sides: 0 (J_A) or 1 (J_B)");
        r.cols = d.columns[k];
        for (int c : r.cols) {
            if (c < 0 || c >= nq) throw std::invalid_argument("qpctrl._step: BarrierRows.columns: no joint " + std::to_string(c));
        }
        r.m = static_cast<int64_t>(r.cols.size());
        r.k = std::min<int64_t>(6, r.m);
        if (r.m < 2) throw std::invalid_argument("qpctrl._step: a barrier's arm of < 2 joints");
        const size_t m = static_cast<size_t>(r.m), kk = static_cast<size_t>(r.k);
        r.J.assign(6 * m, 0.0);
        r.A.assign(6 * m, 0.0);
        r.s.assign(kk, 0.0);
        r.U.assign(6 * kk, 0.0);
        r.VT.assign(kk * m, 0.0);
        r.iwork.assign(8 * kk, 0);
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
    return b;
}

void half_space_settings(HalfSpace& h, const HalfSpaceRecord& d) {
    if (d.normal.size() != 3) throw std::invalid_argument("qpctrl._step: HalfSpaceRows.normal: 3 numbers");
    for (int k = 0; k < 3; ++k) h.normal[k] = d.normal[k];
    h.offset = d.offset;
    h.gain = d.gain;
    h.margin = d.margin;
}
}  // namespace

CompiledStep::CompiledStep(const ModelRecord& model, const LayoutRecord& layout,
                           const ObjectFrameRecord* object, const std::vector<LinkPointRecord>& points,
                           const py::list& terms) {
    Step& s = s_;
    Tree& tr = s.tree;
    tr.build(model);
    if (tr.nq != model.nq) throw std::invalid_argument("qpctrl._step: Model.nq is not its joints'");
    s.nq = tr.nq;
    const int nq = s.nq;
    s.J_A.assign(6 * nq, 0.0);
    s.J_B.assign(6 * nq, 0.0);
    s.J_oa.assign(6 * nq, 0.0);
    s.J_ob.assign(6 * nq, 0.0);
    s.J_obj.assign(6 * nq, 0.0);
    if (tr.frames.size() < 2) throw std::invalid_argument("qpctrl._step: Model: the loop's two frames first");
    // the QP
    const char* L = "Layout";
    s.n_in = layout.n_in;
    s.n_eq = layout.n_eq;
    s.f = field(layout.f, L, "f", 1);
    s.n = static_cast<int>(s.f.rows);
    s.m = s.n + s.n_in + s.n_eq;
    s.H = field(layout.H, L, "H", 2, s.n, s.n);
    s.rows = field(layout.rows, L, "rows", 2, s.n_in + s.n_eq, s.n);
    s.upper = field(layout.upper, L, "upper", 1, s.m);
    s.lower = field(layout.lower, L, "lower", 1, s.m);
    s.Js = field(layout.Js, L, "Js", 2, -1, s.n);
    s.vs = field(layout.vs, L, "vs", 1, s.Js.rows);
    s.sw_rows = field(layout.sw_rows, L, "sw_rows", 2, s.Js.rows, s.n);
    s.Jw = field(layout.Jw, L, "Jw", 2, s.Js.rows, s.n);
    s.vw = field(layout.vw, L, "vw", 1, s.Js.rows);
    s.neg_sw = field(layout.neg_sw, L, "neg_sw", 1, s.Js.rows);
    if (s.n < nq) throw std::invalid_argument("qpctrl._step: Layout: fewer variables than joints");
    s.sense.assign(s.m, 0);
    s.x.assign(s.n, 0.0);
    s.lam.assign(s.m, 0.0);
    if (!layout.daqp.empty()) {
        if (layout.daqp.size() != 6) throw std::invalid_argument("qpctrl._step: Layout.daqp: 6 addresses");
        auto address = [&layout](int i) { return reinterpret_cast<void*>(static_cast<uintptr_t>(layout.daqp[i])); };
        s.daqp.allocate_settings = reinterpret_cast<void (*)(DAQPWorkspace*)>(address(0));
        s.daqp.setup = reinterpret_cast<int (*)(DAQPProblem*, DAQPWorkspace*, c_float*, int)>(address(1));
        s.daqp.update = reinterpret_cast<int (*)(int, DAQPWorkspace*, DAQPProblem*)>(address(2));
        s.daqp.solve = reinterpret_cast<void (*)(DAQPResult*, DAQPWorkspace*)>(address(3));
        s.daqp.free_workspace = reinterpret_cast<void (*)(DAQPWorkspace*)>(address(4));
        s.daqp.free_ldp = reinterpret_cast<void (*)(DAQPWorkspace*)>(address(5));
    }
    s.daqp.allocate_settings(&s.work);
    s.diff.assign(nq, 0.0);
    if (!layout.blas.empty()) {
        if (layout.blas.size() != 5) throw std::invalid_argument("qpctrl._step: Layout.blas: 5 addresses");
        auto address = [&layout](int i) { return static_cast<uintptr_t>(layout.blas[i]); };
        s.blas.syrk = reinterpret_cast<Syrk>(address(0));
        s.blas.gemv = reinterpret_cast<Gemv>(address(1));
        s.blas.dot = reinterpret_cast<Dot>(address(2));
        s.blas.gemm = reinterpret_cast<Gemm>(address(3));
        s.blas.gesdd = reinterpret_cast<Gesdd>(address(4));
    }
    // the object
    s.obj_needed = object != nullptr;
    if (s.obj_needed) {
        s.fa_obj = frame_index(object->frame_a, tr, "ObjectFrame.frame_a");
        s.fb_obj = frame_index(object->frame_b, tr, "ObjectFrame.frame_b");
        s.obj_Ra = field(object->Ra, "ObjectFrame", "Ra", 1, 9);
    }
    for (const LinkPointRecord& d : points) {
        Point pt;
        pt.frame = frame_index(d.frame, tr, "LinkPoint.frame");
        pt.offset = field(d.offset, "LinkPoint", "offset", 1, 3);
        pt.J.assign(3 * nq, 0.0);
        pt.Jf.assign(6 * nq, 0.0);
        s.points.push_back(pt);
    }
    // the terms, by their records' types
    for (auto item : terms) {
        if (py::isinstance<TaskRecord>(item)) {
            s.tasks.push_back(task_term(item.cast<const TaskRecord&>(), s));
        } else if (py::isinstance<ClosureRecord>(item)) {
            if (s.has_closure) throw std::invalid_argument("qpctrl._step: more than one ClosureRecord");
            const auto& c = item.cast<const ClosureRecord&>();
            s.has_closure = true;
            s.closure_hard = c.hard;
            s.closure_settings(c);
            s.closure_rows = c.rows;
            const py::ssize_t mc = static_cast<py::ssize_t>(c.rows.size());
            for (int r : c.rows) {
                if (r < 0 || r >= 6) throw std::invalid_argument("qpctrl._step: ClosureRecord.rows: 0 to 5");
            }
            s.closure_C = field(c.C, "ClosureRecord", "C", 2, mc, nq);
            s.closure_b = field(c.b, "ClosureRecord", "b", 1, mc);
            s.closure_error = field(c.error, "ClosureRecord", "error", 1, 6);
            s.predicted = field(c.predicted, "ClosureRecord", "predicted", 1, mc);
            s.last_qdot = field(c.last_qdot, "ClosureRecord", "last_qdot", 1, nq);
        } else if (py::isinstance<HalfSpaceRecord>(item)) {
            const auto& d = item.cast<const HalfSpaceRecord&>();
            HalfSpace h;
            if (d.point < 0 || d.point >= static_cast<int>(s.points.size())) {
                throw std::invalid_argument("qpctrl._step: HalfSpaceRows.point: no link point " +
                                            std::to_string(d.point));
            }
            h.point = d.point;
            h.C = field(d.C, "HalfSpaceRows", "C", 2, 1, nq);
            h.lower = field(d.lower, "HalfSpaceRows", "lower", 1, 1);
            h.upper = field(d.upper, "HalfSpaceRows", "upper", 1, 1);
            half_space_settings(h, d);
            s.half_spaces.push_back(h);
        } else if (py::isinstance<BarrierRecord>(item)) {
            s.barriers.push_back(barrier_term(item.cast<const BarrierRecord&>(), s));
        } else if (py::isinstance<PositionLimitsRecord>(item)) {
            if (s.has_limits) throw std::invalid_argument("qpctrl._step: more than one PositionLimits");
            const auto& d = item.cast<const PositionLimitsRecord&>();
            s.has_limits = true;
            s.q_lower = field(d.lower, "PositionLimits", "lower", 1, nq);
            s.q_upper = field(d.upper, "PositionLimits", "upper", 1, nq);
            s.limit_gain = d.gain;
            s.k_lower.assign(nq, 0.0);
            s.k_upper.assign(nq, 0.0);
            s.k_span.assign(nq, 0.0);
        } else if (!py::isinstance<ConstantBoxRecord>(item)) {
            throw std::invalid_argument("qpctrl._step: a term's record of type " +
                                        std::string(py::str(py::type::of(item).attr("__name__"))) +
                                        " (expected a _step record)");
        }
    }
    for (const DampingRecord& d : layout.damping) {
        Step::Damping dm;
        dm.error = field(d.error, "Damping", "error", 1);
        const py::ssize_t m_e = dm.error.rows;
        dm.lm = d.lm.has_value();
        if (dm.lm) dm.lm_weight = field(*d.lm, "Damping", "lm", 1, m_e);
        dm.sr_scalar = !d.sr_weight.has_value();
        if (dm.sr_scalar) {
            dm.sr = d.sr;
        } else {
            dm.sr_weight = field(*d.sr_weight, "Damping", "sr_weight", 1, m_e);
        }
        dm.squares.assign(m_e, 0.0);
        s.damping.push_back(dm);
    }
    s.progress_state = field(layout.progress_state, L, "progress_state", 1, 6);
    s.progress_qdot = field(layout.progress_qdot, L, "progress_qdot", 1, nq);
    s.errors_buffer = field(layout.errors, L, "errors", 1);
    s.progress_new.assign(nq, 0.0);
    s.progress_ones.assign(nq, 1.0);
    s.reversal_floor = layout.reversal_floor;
    s.nu_memory = layout.nu_memory;
    s.reversal_share = layout.reversal_share;
    s.progress_rows = layout.progress_rows;
    s.progress_errors = layout.progress_error_rows;
    s.progress_w = layout.progress_w;
    s.progress_tag = layout.progress_tag;
    s.nu_max = layout.nu_max;
    s.progress_floor = layout.progress_floor;
    s.energy_floor = layout.energy_floor;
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
    s.lb = field(layout.lb, L, "lb", 1, nq);
    s.ub = field(layout.ub, L, "ub", 1, nq);
    s.base_lb = field(layout.base_lb, L, "base_lb", 1, nq);
    s.base_ub = field(layout.base_ub, L, "base_ub", 1, nq);
    s.robot_lower = field(layout.robot_lower, L, "robot_lower", 1, nq);
    s.robot_upper = field(layout.robot_upper, L, "robot_upper", 1, nq);
    s.limited = layout.limited;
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

void CompiledStep::configure(const py::list& terms) {
    size_t task = 0, half_space = 0, barrier = 0;
    bool closure = false, limits = false;
    for (auto item : terms) {
        if (py::isinstance<TaskRecord>(item)) {
            const auto& r = item.cast<const TaskRecord&>();
            if (task >= s_.tasks.size() || s_.tasks[task].kind != r.kind()) {
                throw std::invalid_argument("qpctrl._step: configure: the tasks' records differ from the step's");
            }
            TaskTerm& t = s_.tasks[task++];
            t.gain = r.gain;
            if (t.kind == JOINT_LIMITS) {
                const auto& c = static_cast<const CriterionRecord&>(r);
                t.criterion.steep = c.steep;
                t.criterion.zone = c.zone;
                t.criterion.max_step = c.max_step;
            }
        } else if (py::isinstance<ClosureRecord>(item)) {
            if (!s_.has_closure || closure) throw std::invalid_argument("qpctrl._step: configure: a closure the step has not");
            closure = true;
            s_.closure_settings(item.cast<const ClosureRecord&>());
        } else if (py::isinstance<HalfSpaceRecord>(item)) {
            if (half_space >= s_.half_spaces.size()) throw std::invalid_argument("qpctrl._step: configure: more half-spaces than the step's");
            half_space_settings(s_.half_spaces[half_space++], item.cast<const HalfSpaceRecord&>());
        } else if (py::isinstance<BarrierRecord>(item)) {
            if (barrier >= s_.barriers.size()) throw std::invalid_argument("qpctrl._step: configure: more barriers than the step's");
            const auto& d = item.cast<const BarrierRecord&>();
            s_.barriers[barrier].threshold = d.threshold;
            s_.barriers[barrier++].gain = d.gain;
        } else if (py::isinstance<PositionLimitsRecord>(item)) {
            if (!s_.has_limits || limits) throw std::invalid_argument("qpctrl._step: configure: position limits the step has not");
            limits = true;
            const double gain = item.cast<const PositionLimitsRecord&>().gain;
            if (gain != s_.limit_gain) {
                s_.limit_gain = gain;
                s_.limit_dt = -1.0;  // the scaled limits again at the next step
            }
        }
    }
    if (task != s_.tasks.size() || half_space != s_.half_spaces.size() ||
        barrier != s_.barriers.size()) {
        throw std::invalid_argument("qpctrl._step: configure: the terms' records differ from the step's");
    }
}

namespace {
// a record's object field as the typed object it must be (its pybind11 class), the message naming
// the field and the type it holds
template <typename T>
T* typed_field(const py::object& value, const char* field, const char* expected) {
    if (!py::isinstance<T>(value)) {
        throw py::type_error(std::string("qpctrl._step: Binding.") + field + ": expected " +
                             expected + ", got " + Py_TYPE(value.ptr())->tp_name);
    }
    return value.cast<T*>();
}
}  // namespace

void CompiledStep::bind(const BindingRecord& o) {
    static const char* const kFieldNames[kFields] = {
        "record", "q", "qdot", "start", "dt", "status", "softened", "solver", "iterations",
        "solve_time", "implementation", "arena", "step_time"};  // (for messages)
    StepState* state = typed_field<StepState>(o.state, "state", "a _step.StepState");
    ClosureMemory* memory = typed_field<ClosureMemory>(o.memory, "memory", "a _step.ClosureMemory");
    View box_dt = view(o.box_dt, "Binding.box_dt", 1);
    if (box_dt.rows != 1) throw std::invalid_argument("qpctrl._step: Binding.box_dt: expected an array of 1");
    if (!PyType_Check(o.result.ptr())) {
        throw py::type_error(std::string("qpctrl._step: Binding.result: expected a class, got ") +
                             Py_TYPE(o.result.ptr())->tp_name);
    }
    auto* type = reinterpret_cast<PyTypeObject*>(o.result.ptr());
    if (o.fields.size() != static_cast<size_t>(kFields)) {
        throw std::invalid_argument("qpctrl._step: Binding.fields: expected the " +
                                    std::to_string(kFields) + " slots' descriptors of the result, got " +
                                    std::to_string(o.fields.size()));
    }
    std::vector<py::object> descriptors;
    std::vector<Py_ssize_t> offsets;
    for (int f = 0; f < kFields; ++f) {
        py::object d = o.fields[static_cast<size_t>(f)];
        const bool slot = Py_TYPE(d.ptr()) == &PyMemberDescr_Type;
        const PyMemberDef* m = slot ? reinterpret_cast<PyMemberDescrObject*>(d.ptr())->d_member : nullptr;
        if (!slot || m->type != T_OBJECT_EX || (m->flags & READONLY) != 0 ||
            !PyType_IsSubtype(type, reinterpret_cast<PyDescrObject*>(d.ptr())->d_type)) {
            throw py::type_error(std::string("qpctrl._step: Binding.fields[") + std::to_string(f) +
                                 "] (the result's " + kFieldNames[f] +
                                 "): expected a writable __slots__ descriptor of " + type->tp_name +
                                 ", got " + Py_TYPE(d.ptr())->tp_name);
        }
        descriptors.push_back(d);
        offsets.push_back(m->offset);
    }
    result_cls_ = o.result;
    record_ = o.record;
    arena_ = o.arena;
    clock_ = o.clock;
    solver_name_ = py::str(o.solver);
    View arena = view(arena_, "Binding.arena", 1);
    arena_data_ = arena.data;
    arena_size_ = static_cast<size_t>(arena.rows);
    solved_ = o.solved;  // the statuses of daqp's flags 1 and 2 (qpctrl.control.solvers')
    soft_violated_ = o.soft_violated;
    implementation_ = py::str("compiled");
    empty_ = py::tuple();
    state_obj_ = o.state;
    state_ = state;
    memory_obj_ = o.memory;
    memory_ = memory;
    box_dt_obj_ = o.box_dt;
    box_dt_ = box_dt.data;
    field_descriptors_ = std::move(descriptors);
    // the slots written in place when the class has neither __new__ nor __init__ of its own
    const bool plain = type->tp_new == PyBaseObject_Type.tp_new &&
                       type->tp_init == PyBaseObject_Type.tp_init && type->tp_alloc != nullptr;
    slot_offsets_ = plain ? std::move(offsets) : std::vector<Py_ssize_t>();
}

py::object CompiledStep::new_result() const {
    if (slot_offsets_.empty()) return result_cls_();
    auto* type = reinterpret_cast<PyTypeObject*>(result_cls_.ptr());
    PyObject* obj = type->tp_alloc(type, 0);  // every slot NULL (unset)
    if (obj == nullptr) throw py::error_already_set();
    return py::reinterpret_steal<py::object>(obj);
}

void CompiledStep::put(const py::object& result, Field field, const py::handle& value) const {
    if (slot_offsets_.empty()) {  // through the slot's descriptor (a member's __set__)
        PyObject* d = field_descriptors_[field].ptr();
        if (Py_TYPE(d)->tp_descr_set(d, result.ptr(), value.ptr()) != 0) throw py::error_already_set();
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

// an exact Python int as a long long (false if it is not one, or beyond a long long)
bool exact_int(const py::handle& obj, long long& value) {
    if (!PyLong_CheckExact(obj.ptr())) return false;
    value = PyLong_AsLongLong(obj.ptr());
    if (value == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        return false;
    }
    return true;
}

py::object CompiledStep::fast(const py::handle& q, const py::handle& dt_obj,
                              const py::handle& revision_obj, const py::handle& parameters_obj) {
    const double t0 = monotonic();
    if (state_ == nullptr) throw std::logic_error("qpctrl._step: fast() before bind()");
    const StepState& st = *state_;
    if (st.last_q.ptr() != q.ptr() || q.is_none()) return py::none();  // the caller's q: checked in Python
    long long revision = 0, parameters_now = 0;
    if (!exact_int(revision_obj, revision) || st.layout_key != revision * 1000003 + st.solver_revision) {
        return py::none();  // a new layout is due
    }
    if (!exact_int(parameters_obj, parameters_now) || parameters_now != parameters) {
        return py::none();  // a setting changed: the plan reads them again
    }
    double dt = st.period;
    if (!dt_obj.is_none()) {
        if (!PyFloat_CheckExact(dt_obj.ptr())) return py::none();
        dt = PyFloat_AS_DOUBLE(dt_obj.ptr());
    }
    if (!(std::isfinite(dt) && dt > 0.0)) return py::none();  // Python names the field
    if (*box_dt_ != dt) return py::none();  // the base box is made for this dt in Python
    last_t0_ = t0;
    struct OwnClock {
        bool& flag;
        explicit OwnClock(bool& f) : flag(f) { flag = true; }
        ~OwnClock() { flag = false; }
    } own(own_clock_);
    return run(q, dt, st.inside, t0);
}

py::object CompiledStep::run(const py::handle& q, double dt, bool was_inside, double t0) {
    if (state_ == nullptr) throw std::logic_error("qpctrl._step: run() before bind()");
    const py::ssize_t nq = s_.nq;
    const double* q_data = in_array(q, nq, "q");
    // the drift compensation goes on when q is the last step's q_next (LoopClosure.rows)
    bool continuing = false;
    if (s_.drift) {
        const py::object& last = memory_->q_next;
        if (last.ptr() == q.ptr()) {
            continuing = true;
        } else if (!last.is_none()) {
            const double* l = in_array(last, nq, "ClosureMemory.q_next");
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
    StepState& st = *state_;
    if (s_.drift) memory_->q_next = q_next;  // LoopClosure.after_step's record
    st.chain_q = py::reinterpret_borrow<py::object>(q);  // the Python chain catches up only when read
    st.last_q = q_next;
    st.inside = s_.inside;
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
    st.last = res;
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
    if (nargs != 4) {
        PyErr_Format(PyExc_TypeError,
                     "fast(q, dt, revision, parameters) takes 4 arguments, got %zd", nargs);
        return nullptr;
    }
    auto* core = static_cast<CompiledStep*>(PyCapsule_GetPointer(self, kFastCapsule));
    if (core == nullptr) return nullptr;
    try {
        return core->fast(args[0], args[1], args[2], args[3]).release().ptr();
    } catch (py::error_already_set& e) {
        e.restore();
    } catch (...) {
        py::detail::try_translate_exceptions();  // as pybind11 does for a bound method
    }
    return nullptr;
}

PyMethodDef fast_def = {"fast", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)()>(fast_call)),
                        METH_FASTCALL,
                        "fast(q, dt, revision, parameters): CompiledStep.fast, called through vectorcall"};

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

// a record's class: constructed empty or with its fields by keyword (each field typed: pybind11
// refuses a value of another type, naming it), its fields read and written as attributes
template <typename Record, typename... Base>
py::class_<Record, Base...> record_class(py::module_& m, const char* name, const char* doc) {
    py::class_<Record, Base...> cls(m, name, doc);
    cls.def(py::init([cls](const py::kwargs& fields) {
        Record r;
        py::object self = py::cast(r);  // (a copy the fields are set on, then returned)
        for (auto item : fields) {
            const std::string key = py::str(item.first);
            if (!py::hasattr(cls, key.c_str()) || key.rfind("_", 0) == 0) {
                throw py::type_error(std::string(py::str(cls.attr("__name__"))) +
                                     "(): unknown field '" + key + "'");
            }
            self.attr(item.first) = item.second;
        }
        return self.cast<Record>();
    }));
    return cls;
}

void bind_dynamics(py::module_& m);  // dynamics.cpp

PYBIND11_MODULE(_step, m) {
    m.doc() = "qpctrl's compiled control step (see qpctrl.control.compiled)";
    record_class<ModelRecord>(m, "Model", "The model's revolute and prismatic joints and the frames the terms read")
        .def_readwrite("nq", &ModelRecord::nq)
        .def_readwrite("parents", &ModelRecord::parents)
        .def_readwrite("idx_q", &ModelRecord::idx_q)
        .def_readwrite("placements", &ModelRecord::placements)
        .def_readwrite("axes", &ModelRecord::axes)
        .def_readwrite("kinds", &ModelRecord::kinds)
        .def_readwrite("frame_joints", &ModelRecord::frame_joints)
        .def_readwrite("frame_placements", &ModelRecord::frame_placements);
    record_class<DampingRecord>(m, "Damping", "One soft task's damping μ")
        .def_readwrite("error", &DampingRecord::error)
        .def_readwrite("lm", &DampingRecord::lm)
        .def_readwrite("sr", &DampingRecord::sr)
        .def_readwrite("sr_weight", &DampingRecord::sr_weight);
    record_class<LayoutRecord>(m, "Layout", "The QP's arrays, the boxes, the damping, BLAS and daqp")
        .def_readwrite("n_in", &LayoutRecord::n_in)
        .def_readwrite("n_eq", &LayoutRecord::n_eq)
        .def_readwrite("H", &LayoutRecord::H)
        .def_readwrite("f", &LayoutRecord::f)
        .def_readwrite("rows", &LayoutRecord::rows)
        .def_readwrite("upper", &LayoutRecord::upper)
        .def_readwrite("lower", &LayoutRecord::lower)
        .def_readwrite("Js", &LayoutRecord::Js)
        .def_readwrite("vs", &LayoutRecord::vs)
        .def_readwrite("sw_rows", &LayoutRecord::sw_rows)
        .def_readwrite("Jw", &LayoutRecord::Jw)
        .def_readwrite("vw", &LayoutRecord::vw)
        .def_readwrite("neg_sw", &LayoutRecord::neg_sw)
        .def_readwrite("lb", &LayoutRecord::lb)
        .def_readwrite("ub", &LayoutRecord::ub)
        .def_readwrite("base_lb", &LayoutRecord::base_lb)
        .def_readwrite("base_ub", &LayoutRecord::base_ub)
        .def_readwrite("robot_lower", &LayoutRecord::robot_lower)
        .def_readwrite("robot_upper", &LayoutRecord::robot_upper)
        .def_readwrite("limited", &LayoutRecord::limited)
        .def_readwrite("damping", &LayoutRecord::damping)
        .def_readwrite("progress_state", &LayoutRecord::progress_state)
        .def_readwrite("progress_qdot", &LayoutRecord::progress_qdot)
        .def_readwrite("errors", &LayoutRecord::errors)
        .def_readwrite("progress_rows", &LayoutRecord::progress_rows)
        .def_readwrite("progress_error_rows", &LayoutRecord::progress_error_rows)
        .def_readwrite("progress_w", &LayoutRecord::progress_w)
        .def_readwrite("progress_tag", &LayoutRecord::progress_tag)
        .def_readwrite("nu_max", &LayoutRecord::nu_max)
        .def_readwrite("progress_floor", &LayoutRecord::progress_floor)
        .def_readwrite("energy_floor", &LayoutRecord::energy_floor)
        .def_readwrite("reversal_floor", &LayoutRecord::reversal_floor)
        .def_readwrite("nu_memory", &LayoutRecord::nu_memory)
        .def_readwrite("reversal_share", &LayoutRecord::reversal_share)
        .def_readwrite("blas", &LayoutRecord::blas)
        .def_readwrite("daqp", &LayoutRecord::daqp);
    record_class<ObjectFrameRecord>(m, "ObjectFrame", "The held object's two frames and its orientation in A")
        .def_readwrite("frame_a", &ObjectFrameRecord::frame_a)
        .def_readwrite("frame_b", &ObjectFrameRecord::frame_b)
        .def_readwrite("Ra", &ObjectFrameRecord::Ra);
    record_class<LinkPointRecord>(m, "LinkPoint", "A point fixed on a link: its frame, its offset")
        .def_readwrite("frame", &LinkPointRecord::frame)
        .def_readwrite("offset", &LinkPointRecord::offset);
    py::class_<TermRecord>(m, "Term", "The base of every term's record");
    py::class_<TaskRecord, TermRecord>(m, "TaskRows", "What every task's record holds: J, v, error, gain")
        .def_readwrite("J", &TaskRecord::J)
        .def_readwrite("v", &TaskRecord::v)
        .def_readwrite("error", &TaskRecord::error)
        .def_readwrite("gain", &TaskRecord::gain);
    record_class<ObjectPointRecord, TaskRecord>(m, "ObjectPointTask", "The object point's target and velocity")
        .def_readwrite("target", &ObjectPointRecord::target)
        .def_readwrite("target_velocity", &ObjectPointRecord::target_velocity);
    record_class<PlaneRecord, TaskRecord>(m, "PointOnPlaneTask", "The plane [u; u̇; d; ḋ]")
        .def_readwrite("plane", &PlaneRecord::plane);
    record_class<PoseRecord, TaskRecord>(m, "ObjectPoseTask", "The pose's target [p; R by columns] and twist")
        .def_readwrite("target", &PoseRecord::target)
        .def_readwrite("target_velocity", &PoseRecord::target_velocity);
    record_class<CriterionRecord, TaskRecord>(m, "JointLimitCriterion", "The criterion's arrays and settings")
        .def_readwrite("lower", &CriterionRecord::lower)
        .def_readwrite("upper", &CriterionRecord::upper)
        .def_readwrite("middle", &CriterionRecord::middle)
        .def_readwrite("span", &CriterionRecord::span)
        .def_readwrite("scale", &CriterionRecord::scale)
        .def_readwrite("bounded", &CriterionRecord::bounded)
        .def_readwrite("Z", &CriterionRecord::Z)
        .def_readwrite("steep", &CriterionRecord::steep)
        .def_readwrite("zone", &CriterionRecord::zone)
        .def_readwrite("max_step", &CriterionRecord::max_step);
    record_class<PostureRecord, TaskRecord>(m, "PostureTask", "The joints' targets and indices")
        .def_readwrite("target", &PostureRecord::target)
        .def_readwrite("index", &PostureRecord::index);
    record_class<DampingTaskRecord, TaskRecord>(m, "DampingTask", "J = I, v* = 0");
    record_class<LinkPointTaskRecord, TaskRecord>(m, "LinkPointTask", "A link point's target")
        .def_readwrite("point", &LinkPointTaskRecord::point)
        .def_readwrite("target", &LinkPointTaskRecord::target)
        .def_readwrite("target_velocity", &LinkPointTaskRecord::target_velocity)
        .def_readwrite("held", &LinkPointTaskRecord::held);
    record_class<LinkOrientationRecord, TaskRecord>(m, "LinkOrientationTask", "A link's orientation target")
        .def_readwrite("frame", &LinkOrientationRecord::frame)
        .def_readwrite("aligned", &LinkOrientationRecord::aligned)
        .def_readwrite("R_ref", &LinkOrientationRecord::R_ref)
        .def_readwrite("link_axis", &LinkOrientationRecord::link_axis)
        .def_readwrite("direction", &LinkOrientationRecord::direction)
        .def_readwrite("basis", &LinkOrientationRecord::basis)
        .def_readwrite("target_velocity", &LinkOrientationRecord::target_velocity);
    record_class<ClosureRecord, TermRecord>(m, "ClosureRecord", "The loop closure's rows, arrays and settings")
        .def_readwrite("hard", &ClosureRecord::hard)
        .def_readwrite("rows", &ClosureRecord::rows)
        .def_readwrite("C", &ClosureRecord::C)
        .def_readwrite("b", &ClosureRecord::b)
        .def_readwrite("error", &ClosureRecord::error)
        .def_readwrite("predicted", &ClosureRecord::predicted)
        .def_readwrite("last_qdot", &ClosureRecord::last_qdot)
        .def_readwrite("drift_compensation", &ClosureRecord::drift_compensation)
        .def_readwrite("gain", &ClosureRecord::gain)
        .def_readwrite("jump", &ClosureRecord::jump)
        .def_readwrite("check_step2", &ClosureRecord::check_step2)
        .def_readwrite("check_change", &ClosureRecord::check_change)
        .def_readwrite("max_corrections", &ClosureRecord::max_corrections);
    record_class<HalfSpaceRecord, TermRecord>(m, "HalfSpaceRows", "A half-space's row and settings")
        .def_readwrite("point", &HalfSpaceRecord::point)
        .def_readwrite("C", &HalfSpaceRecord::C)
        .def_readwrite("lower", &HalfSpaceRecord::lower)
        .def_readwrite("upper", &HalfSpaceRecord::upper)
        .def_readwrite("normal", &HalfSpaceRecord::normal)
        .def_readwrite("offset", &HalfSpaceRecord::offset)
        .def_readwrite("gain", &HalfSpaceRecord::gain)
        .def_readwrite("margin", &HalfSpaceRecord::margin);
    record_class<BarrierRecord, TermRecord>(m, "BarrierRows", "A singularity barrier's rows and settings")
        .def_readwrite("sides", &BarrierRecord::sides)
        .def_readwrite("columns", &BarrierRecord::columns)
        .def_readwrite("C", &BarrierRecord::C)
        .def_readwrite("lower", &BarrierRecord::lower)
        .def_readwrite("upper", &BarrierRecord::upper)
        .def_readwrite("sigma", &BarrierRecord::sigma)
        .def_readwrite("gradient", &BarrierRecord::gradient)
        .def_readwrite("threshold", &BarrierRecord::threshold)
        .def_readwrite("gain", &BarrierRecord::gain);
    record_class<PositionLimitsRecord, TermRecord>(m, "PositionLimits", "The position limits' box")
        .def_readwrite("lower", &PositionLimitsRecord::lower)
        .def_readwrite("upper", &PositionLimitsRecord::upper)
        .def_readwrite("gain", &PositionLimitsRecord::gain);
    record_class<ConstantBoxRecord, TermRecord>(m, "ConstantBox", "A box folded into the layout's base box");
    record_class<BindingRecord>(m, "Binding", "What a finished step hands back to Python")
        .def_readwrite("result", &BindingRecord::result)
        .def_readwrite("record", &BindingRecord::record)
        .def_readwrite("arena", &BindingRecord::arena)
        .def_readwrite("clock", &BindingRecord::clock)
        .def_readwrite("solver", &BindingRecord::solver)
        .def_readwrite("solved", &BindingRecord::solved)
        .def_readwrite("soft_violated", &BindingRecord::soft_violated)
        .def_readwrite("state", &BindingRecord::state)
        .def_readwrite("memory", &BindingRecord::memory)
        .def_readwrite("fields", &BindingRecord::fields)
        .def_readwrite("box_dt", &BindingRecord::box_dt);
    record_class<StepState>(m, "StepState", "A controller's step state, read and written in place")
        .def_readwrite("last_q", &StepState::last_q)
        .def_readwrite("chain_q", &StepState::chain_q)
        .def_readwrite("last", &StepState::last)
        .def_readwrite("inside", &StepState::inside)
        .def_readwrite("layout_key", &StepState::layout_key)
        .def_readwrite("solver_revision", &StepState::solver_revision)
        .def_readwrite("period", &StepState::period);
    record_class<ClosureMemory>(m, "ClosureMemory", "The loop closure's memory of the last step")
        .def_readwrite("q_next", &ClosureMemory::q_next);
    py::class_<CompiledStep>(m, "CompiledStep")
        .def(py::init<const ModelRecord&, const LayoutRecord&, const ObjectFrameRecord*,
                      const std::vector<LinkPointRecord>&, const py::list&>(),
             py::arg("model"), py::arg("layout"), py::arg("object").none(true), py::arg("points"),
             py::arg("terms"))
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
    bind_dynamics(m);
}
