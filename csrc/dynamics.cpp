// qpctrl's compiled closed-loop dynamics (qpctrl._step.ClosedLoop): the kernels of
// qpctrl.dynamics.ClosedLoopDynamics (000 §4) in one call each, on the model Python builds (the
// robot's, numbered depth first, the object's inertia on its hand, the gravity set), rebuilt here
// from its record with the same joints, placements and inertias:
//
//   kinematics  pinocchio's forwardKinematics (q, q̇, q̈ = 0) and computeJointJacobians, the loop
//               frames' Jacobians and classical accelerations (LOCAL_WORLD_ALIGNED): J_c and
//               J̇_c q̇ on the loop's rows (eq. 7, 13), and the closure error [p_A − p_B; log₃(R_A R_Bᵀ)];
//   dependent   G = −J_d⁻¹ J_a and c_d = −J_d⁻¹ J̇_c q̇ (eq. 11, 13) by one LU of the passive block
//               J_d, written into [S | c] (q̈ = S q̈_a + c); the cheap invertibility proof of the
//               Python step (σ_min ≥ 1/‖J_d⁻¹‖_F), and where it fails the SVD's verdict;
//   inverse     Γ_tr = RNEA(q, q̇, S q̈_a + c), τ_a = Sᵀ Γ_tr (eq. 21-23);
//   direct      A_tr = CRBA(q), M_a = Sᵀ A_tr S, h_a = Sᵀ RNEA(q, q̇, c), M_a q̈_a = τ_a − h_a by
//               Cholesky (§4.3, eq. 24);
//   stage       the direct model with Baumgarte's terms in the closure at acceleration level
//               (the simulator's RK4 stage: qpctrl.dynamics.simulation).
//
// pinocchio's own algorithms on the same model give the same numbers as the Python step's calls of
// them; the linear algebra is Eigen's where the Python step calls LAPACK (an LU with partial
// pivoting for dgesv, a Cholesky for dposv): they agree to rounding (tests/test_dynamics.py's
// compiled section asks 1e-10). Every result is written into the Python object's own arrays ([S | c], M_a, h_a,
// A_tr, J_c, the closure error), so that the rest of ClosedLoopDynamics reads them as after its
// own step. A code says what happened: 0 done, 1 the passive block is singular (the Python step
// then names the singularity), 2 M_a is not positive definite.

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/energy.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/spatial/explog.hpp>
#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <pybind11/stl.h>

#include <algorithm>
#include <cmath>

#include "common.hpp"

using namespace qpctrl_step;  // NOLINT (this file is part of the module)

namespace {

using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// a row-major numpy matrix (its rows contiguous, a row stride) as an Eigen map
Eigen::Map<RowMatrix, 0, Eigen::OuterStride<>> matrix(const View& v) {
    return {v.data, v.rows, v.cols, Eigen::OuterStride<>(v.stride)};
}

class ClosedLoop {
  public:
    // `model`: the joints and the two loop frames (A, B) as frames of interest; `inertias`: per
    // joint (the universe first) its mass, centre of mass (3) and rotational inertia about it
    // (3 × 3 row by row): 13 numbers; `armature` (nq) and `gravity` (3): the model's; `rows`: the
    // loop's rows of the relative twist; `actuated`, `dependent`: the coordinates of q_a and of the
    // other joints; `rtol`: the singular threshold (SINGULAR_RTOL). The arrays are the Python
    // object's: [S | c] (nq × (n + 1)), M_a (n × n), h_a (n), A_tr (nq × nq), J_c (m × nq, its rows
    // contiguous) and the closure error (6).
    ClosedLoop(const ModelRecord& record, const std::vector<std::vector<double>>& inertias,
               const std::vector<double>& armature, const std::vector<double>& gravity,
               const std::vector<int>& rows, const std::vector<int>& actuated,
               const std::vector<int>& dependent, double rtol, const py::handle& Sc,
               const py::handle& M_a, const py::handle& h_a, const py::handle& M,
               const py::handle& J_c, const py::handle& error)
        : rows_(rows), a_(actuated), d_(dependent), rtol_(rtol) {
        build_model(record, model_, frames_);
        if (frames_.size() != 2) {
            throw std::invalid_argument("qpctrl._step: ClosedLoop: the model's frames of interest must be the loop's two (A, B)");
        }
        if (static_cast<int>(inertias.size()) != model_.njoints) {
            throw std::invalid_argument("qpctrl._step: ClosedLoop: inertias: one per joint (the universe first)");
        }
        for (int j = 0; j < model_.njoints; ++j) {
            const std::vector<double>& y = inertias[j];
            if (y.size() != 13) throw std::invalid_argument("qpctrl._step: ClosedLoop: inertias: 13 numbers per joint");
            Eigen::Matrix3d I;
            for (int r = 0; r < 3; ++r) {
                for (int c = 0; c < 3; ++c) I(r, c) = y[4 + 3 * r + c];
            }
            model_.inertias[j] = pinocchio::Inertia(y[0], Eigen::Vector3d(y[1], y[2], y[3]), I);
        }
        nq_ = model_.nq;
        if (static_cast<int>(armature.size()) != nq_ || gravity.size() != 3) {
            throw std::invalid_argument("qpctrl._step: ClosedLoop: armature (nq) and gravity (3)");
        }
        for (int i = 0; i < nq_; ++i) model_.armature[i] = armature[i];
        model_.gravity.linear(Eigen::Vector3d(gravity[0], gravity[1], gravity[2]));
        model_.gravity.angular().setZero();
        m_ = static_cast<int>(rows_.size());
        n_ = static_cast<int>(a_.size());
        if (m_ < 1 || m_ > 6 || static_cast<int>(d_.size()) != m_ || n_ + m_ != nq_) {
            throw std::invalid_argument("qpctrl._step: ClosedLoop: as many dependent joints as loop rows, and every joint actuated or dependent");
        }
        for (int r : rows_) {
            if (r < 0 || r > 5) throw std::invalid_argument("qpctrl._step: ClosedLoop: rows in 0..5");
        }
        for (int i : a_) check_index(i);
        for (int i : d_) check_index(i);
        data_ = pinocchio::Data(model_);
        Sc_ = field(Sc, "ClosedLoop", "Sc", 2, nq_, n_ + 1);
        M_a_ = field(M_a, "ClosedLoop", "M_a", 2, n_, n_);
        h_a_ = field(h_a, "ClosedLoop", "h_a", 1, n_);
        M_ = field(M, "ClosedLoop", "M", 2, nq_, nq_);
        J_c_ = field(J_c, "ClosedLoop", "J_c", 2, m_, nq_);
        error_ = field(error, "ClosedLoop", "error", 1, 6);
        zero_ = Eigen::VectorXd::Zero(nq_);
        q_.resize(nq_);
        v_.resize(nq_);
        J6_.resize(6, nq_);
        JA_ = pinocchio::Data::Matrix6x::Zero(6, nq_);
        JB_ = pinocchio::Data::Matrix6x::Zero(6, nq_);
        bias_.resize(m_);
        rhs_.resize(m_, n_ + 1);
        J_d_.resize(m_, m_);
        S_.resize(nq_, n_);
        c_.resize(nq_);
        MS_.resize(nq_, n_);
        qdd_.resize(nq_);
        x_.resize(n_);
    }

    int nq() const { return nq_; }

    // J_c, J̇_c q̇ and the closure error at (q, q̇) (ClosedLoopDynamics._kinematics)
    void kinematics(const py::handle& q, const py::handle& v) {
        load(q, v);
        pass();
    }

    // kinematics, then [S | c] (_prepare): 0, or 1 where the passive block is singular
    int prepare(const py::handle& q, const py::handle& v) {
        load(q, v);
        pass();
        return dependent();
    }

    // τ_a at (q, q̇) for q̈_a (inverse): 0 (τ_a in tau), or 1
    int inverse(const py::handle& q, const py::handle& v, const py::handle& qdd_a,
                const py::handle& tau) {
        load(q, v);
        const double* aa = in_array(qdd_a, n_, "qdd_a");
        double* out = out_array(tau, n_, "tau");
        pass();
        if (const int code = dependent()) return code;
        qdd_ = c_;
        for (int k = 0; k < n_; ++k) qdd_ += S_.col(k) * aa[k];
        const Eigen::VectorXd& gamma = pinocchio::rnea(model_, data_, q_, v_, qdd_);
        Eigen::Map<Eigen::VectorXd>(out, n_).noalias() = S_.transpose() * gamma;
        return 0;
    }

    // q̈_a at (q, q̇) under τ_a (direct): 0 (q̈_a in qdd_a), 1 or 2
    int direct(const py::handle& q, const py::handle& v, const py::handle& tau_a,
               const py::handle& qdd_a) {
        load(q, v);
        const double* ta = in_array(tau_a, n_, "tau_a");
        double* out = out_array(qdd_a, n_, "qdd_a");
        pass();
        if (const int code = dependent()) return code;
        return reduced(ta, out);
    }

    // q̈ of every joint under τ_a (accelerations, the tree's order): 0, 1 or 2
    int accelerations(const py::handle& q, const py::handle& v, const py::handle& tau_a,
                      const py::handle& qdd) {
        load(q, v);
        const double* ta = in_array(tau_a, n_, "tau_a");
        double* out = out_array(qdd, nq_, "qdd");
        pass();
        if (const int code = dependent()) return code;
        if (const int code = reduced(ta, x_.data())) return code;
        full(out);
        return 0;
    }

    // the simulator's stage (_stage): q̈ under τ_a with Baumgarte's terms kp e + kd J_c q̇ in
    // the closure at acceleration level: 0 (q̈ in qdd), 1 or 2
    int stage(const py::handle& q, const py::handle& v, const py::handle& tau_a, double kp, double kd,
              const py::handle& qdd) {
        load(q, v);
        const double* ta = in_array(tau_a, n_, "tau_a");
        double* out = out_array(qdd, nq_, "qdd");
        pass();
        if (kp != 0.0 || kd != 0.0) {
            auto J_c = matrix(J_c_);
            for (int r = 0; r < m_; ++r) {
                bias_[r] += kd * J_c.row(r).dot(v_);
                bias_[r] += error_[rows_[r]] * kp;
            }
        }
        if (const int code = dependent()) return code;
        if (const int code = reduced(ta, x_.data())) return code;
        full(out);
        return 0;
    }

    // −Σ m_i gᵀ c_i at the last state (pinocchio's computePotentialEnergy)
    double potential() { return pinocchio::computePotentialEnergy(model_, data_); }

  private:
    pinocchio::Model model_;
    pinocchio::Data data_;
    std::vector<pinocchio::FrameIndex> frames_;
    std::vector<int> rows_, a_, d_;
    double rtol_;
    int nq_ = 0, n_ = 0, m_ = 0;
    View Sc_, M_a_, h_a_, M_, J_c_, error_;
    Eigen::VectorXd zero_, q_, v_, bias_, c_, qdd_, x_;
    Eigen::MatrixXd J6_, rhs_, J_d_, S_, MS_;
    pinocchio::Data::Matrix6x JA_, JB_;

    void check_index(int i) const {
        if (i < 0 || i >= nq_) throw std::invalid_argument("qpctrl._step: ClosedLoop: no coordinate " + std::to_string(i));
    }

    void load(const py::handle& q, const py::handle& v) {
        q_ = Eigen::Map<const Eigen::VectorXd>(in_array(q, nq_, "q"), nq_);
        v_ = Eigen::Map<const Eigen::VectorXd>(in_array(v, nq_, "qd"), nq_);
    }

    // one kinematics pass: J_c, J̇_c q̇ (into bias_) and the closure error
    void pass() {
        pinocchio::forwardKinematics(model_, data_, q_, v_, zero_);
        pinocchio::computeJointJacobians(model_, data_);
        JA_.setZero();
        JB_.setZero();
        pinocchio::getFrameJacobian(model_, data_, frames_[0], pinocchio::LOCAL_WORLD_ALIGNED, JA_);
        pinocchio::getFrameJacobian(model_, data_, frames_[1], pinocchio::LOCAL_WORLD_ALIGNED, JB_);
        const pinocchio::Motion aA = pinocchio::getFrameClassicalAcceleration(
            model_, data_, frames_[0], pinocchio::LOCAL_WORLD_ALIGNED);
        const pinocchio::Motion aB = pinocchio::getFrameClassicalAcceleration(
            model_, data_, frames_[1], pinocchio::LOCAL_WORLD_ALIGNED);
        const Eigen::Matrix<double, 6, 1> b6 = aA.toVector() - aB.toVector();
        auto J_c = matrix(J_c_);
        for (int r = 0; r < m_; ++r) {
            J_c.row(r) = JA_.row(rows_[r]) - JB_.row(rows_[r]);
            bias_[r] = b6[rows_[r]];
        }
        const pinocchio::SE3& A = data_.oMf[frames_[0]];
        const pinocchio::SE3& B = data_.oMf[frames_[1]];
        Eigen::Map<Eigen::Vector3d>(error_.data) = A.translation() - B.translation();
        const Eigen::Matrix3d R = A.rotation() * B.rotation().transpose();
        Eigen::Map<Eigen::Vector3d>(error_.data + 3) = pinocchio::log3(R);
    }

    // G and c_d from the passive block, into [S | c] (Python's and this object's): 0, or 1
    int dependent() {
        auto J_c = matrix(J_c_);
        for (int k = 0; k < m_; ++k) J_d_.col(k) = J_c.col(d_[k]);
        for (int k = 0; k < n_; ++k) rhs_.col(k) = J_c.col(a_[k]);
        rhs_.col(n_) = bias_;
        const Eigen::PartialPivLU<Eigen::MatrixXd> lu(J_d_);
        const double norm_J_d = J_d_.norm();
        bool exact = true;  // dgesv's info = 0: no pivot exactly zero
        for (int k = 0; k < m_; ++k) exact = exact && lu.matrixLU()(k, k) != 0.0;
        const double inv_norm = exact ? lu.inverse().norm() : INFINITY;
        if (!(inv_norm * rtol_ * std::max(1.0, norm_J_d) < 1.0)) {
            // the proof failed: the SVD decides, as ClosedLoopDynamics._check_singular does
            if (!J_d_.allFinite()) return 1;
            const Eigen::JacobiSVD<Eigen::MatrixXd> svd(J_d_);
            const auto& sv = svd.singularValues();
            if (!exact || sv[m_ - 1] <= rtol_ * std::max(1.0, sv[0])) return 1;
        }
        const Eigen::MatrixXd X = lu.solve(rhs_);
        auto Sc = matrix(Sc_);
        for (int k = 0; k < m_; ++k) Sc.row(d_[k]) = -X.row(k);
        for (int k = 0; k < n_; ++k) {
            Sc.row(a_[k]).setZero();
            Sc(a_[k], k) = 1.0;
        }
        S_ = Sc.leftCols(n_);
        c_ = Sc.col(n_);
        return 0;
    }

    // q̈_a under τ_a at the state of the last dependent(), into out: 0, or 2 (M_a not positive
    // definite); A_tr, M_a and h_a written into the Python object's arrays
    int reduced(const double* tau_a, double* out) {
        pinocchio::crba(model_, data_, q_, pinocchio::Convention::LOCAL);
        data_.M.triangularView<Eigen::StrictlyLower>() =
            data_.M.transpose().triangularView<Eigen::StrictlyLower>();
        matrix(M_) = data_.M;
        MS_.noalias() = data_.M * S_;
        auto M_a = matrix(M_a_);
        M_a.noalias() = S_.transpose() * MS_;
        const Eigen::VectorXd& h = pinocchio::rnea(model_, data_, q_, v_, c_);
        Eigen::Map<Eigen::VectorXd> h_a(h_a_.data, n_);
        h_a.noalias() = S_.transpose() * h;
        const Eigen::LLT<Eigen::MatrixXd> llt{Eigen::MatrixXd(M_a)};
        if (llt.info() != Eigen::Success) return 2;
        Eigen::Map<Eigen::VectorXd>(out, n_) =
            llt.solve(Eigen::Map<const Eigen::VectorXd>(tau_a, n_) - h_a);
        return 0;
    }

    // q̈ = S q̈_a + c, q̈_a in x_
    void full(double* out) const {
        Eigen::Map<Eigen::VectorXd> qdd(out, nq_);
        qdd = c_;
        qdd.noalias() += S_ * x_;
    }
};

}  // namespace

void bind_dynamics(py::module_& m) {
    py::class_<ClosedLoop>(m, "ClosedLoop", "The closed-loop dynamics' kernels (qpctrl.dynamics.ClosedLoopDynamics)")
        .def(py::init<const ModelRecord&, const std::vector<std::vector<double>>&,
                      const std::vector<double>&, const std::vector<double>&,
                      const std::vector<int>&, const std::vector<int>&, const std::vector<int>&,
                      double, const py::handle&, const py::handle&, const py::handle&,
                      const py::handle&, const py::handle&, const py::handle&>(),
             py::arg("model"), py::arg("inertias"), py::arg("armature"), py::arg("gravity"),
             py::arg("rows"), py::arg("actuated"), py::arg("dependent"), py::arg("rtol"),
             py::arg("Sc"), py::arg("M_a"), py::arg("h_a"), py::arg("M"), py::arg("J_c"),
             py::arg("error"))
        .def_property_readonly("nq", &ClosedLoop::nq)
        .def("kinematics", &ClosedLoop::kinematics)
        .def("prepare", &ClosedLoop::prepare)
        .def("inverse", &ClosedLoop::inverse)
        .def("direct", &ClosedLoop::direct)
        .def("accelerations", &ClosedLoop::accelerations)
        .def("stage", &ClosedLoop::stage)
        .def("potential", &ClosedLoop::potential);
}
