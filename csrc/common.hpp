// What the compiled step (step.cpp) and the compiled closed-loop dynamics (dynamics.cpp) share:
// views of the numpy arrays Python hands over (checked: float64, rows contiguous, their sizes), the
// model's record (_step.Model) and the pinocchio model rebuilt from it.
#pragma once

#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <stdexcept>
#include <string>
#include <vector>

namespace py = pybind11;

// (a named namespace: the records are one type in both files, bound once by the module)
namespace qpctrl_step {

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

inline View view(const py::handle& obj, const char* what, int ndim, bool writable = true) {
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
        throw std::invalid_argument(std::string("qpctrl._step: ") + what + " must be a " +
                                    std::to_string(ndim) + "-D float64 array with contiguous rows");
    }
    v.owner = py::reinterpret_borrow<py::object>(obj);
    return v;
}

// a record's array field: float64, rows contiguous, `rows` long (-1: any), `cols` wide for a
// 2-D one (-1: any); std::invalid_argument naming the record's field otherwise
inline View field(const py::handle& array, const char* record, const char* name, int ndim,
           py::ssize_t rows = -1, py::ssize_t cols = -1) {
    const std::string what = std::string(record) + "." + name;
    View v = view(array, what.c_str(), ndim);
    if ((rows >= 0 && v.rows != rows) || (ndim == 2 && cols >= 0 && v.cols != cols)) {
        std::string expected = rows >= 0 ? std::to_string(rows) : std::string("any");
        if (ndim == 2) expected += " × " + (cols >= 0 ? std::to_string(cols) : std::string("any"));
        std::string got = std::to_string(v.rows);
        if (ndim == 2) got += " × " + std::to_string(v.cols);
        throw std::invalid_argument("qpctrl._step: " + what + ": expected an array of " + expected +
                                    ", got " + got);
    }
    return v;
}

// _step.Model: the model's joints (revolute, prismatic) and the frames of interest
struct ModelRecord {
    int nq = 0;
    std::vector<int> parents, idx_q;                    // per joint (0: the universe)
    std::vector<std::vector<double>> placements, axes;  // per joint: [R row-major; p] (12), its axis (3)
    std::vector<std::string> kinds;                     // per joint: pinocchio's shortname
    std::vector<int> frame_joints;                      // per frame of interest: its parent joint
    std::vector<std::vector<double>> frame_placements;  // and its placement there (12)
};

// the data of a 1-D float64 array of n: a C-contiguous, aligned numpy array of numpy's own native
// float64 descriptor directly (the step's q, closure._q_next), any other through the buffer protocol
inline double* array_data(const py::handle& obj, py::ssize_t n, const char* what, bool writable) {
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

inline double* out_array(const py::handle& obj, py::ssize_t n, const char* what) {
    return array_data(obj, n, what, true);
}

inline const double* in_array(const py::handle& obj, py::ssize_t n, const char* what) {
    return array_data(obj, n, what, false);
}

// -- the model record's pinocchio model ----------------------------------------------------------
// a placement [R row by row; p] (12 numbers) as an SE3
inline pinocchio::SE3 se3(const std::vector<double>& pl, const char* what) {
    if (pl.size() != 12) {
        throw std::invalid_argument(std::string("qpctrl._step: Model.") + what +
                                    ": expected 12 numbers (R row by row, then p), got " +
                                    std::to_string(pl.size()));
    }
    Eigen::Matrix3d R;
    Eigen::Vector3d p;
    for (int a = 0; a < 3; ++a) {
        for (int b = 0; b < 3; ++b) R(a, b) = pl[3 * a + b];
        p(a) = pl[9 + a];
    }
    return pinocchio::SE3(R, p);
}

// the record's joints and frames of interest appended to `model` (its frames' indices into `frames`),
// checked: the joints in their model's order, revolute or prismatic
inline void build_model(const ModelRecord& m, pinocchio::Model& model,
                        std::vector<pinocchio::FrameIndex>& frames) {
    const int njoints = static_cast<int>(m.parents.size());
    if (m.idx_q.size() != m.parents.size() || m.placements.size() != m.parents.size() ||
        m.axes.size() != m.parents.size() || m.kinds.size() != m.parents.size() ||
        m.frame_joints.size() != m.frame_placements.size()) {
        throw std::invalid_argument(
            "qpctrl._step: Model: parents, idx_q, placements, axes and kinds must have one entry "
            "per joint, frame_joints and frame_placements one per frame");
    }
    for (int j = 1; j < njoints; ++j) {
        const pinocchio::SE3 M = se3(m.placements[j], "placements");
        const int parent = m.parents[j];
        const std::string name = "joint_" + std::to_string(j);
        const std::string& kind = m.kinds[j];
        pinocchio::JointIndex id;
        if (kind == "JointModelRX") {
            id = model.addJoint(parent, pinocchio::JointModelRX(), M, name);
        } else if (kind == "JointModelRY") {
            id = model.addJoint(parent, pinocchio::JointModelRY(), M, name);
        } else if (kind == "JointModelRZ") {
            id = model.addJoint(parent, pinocchio::JointModelRZ(), M, name);
        } else if (kind == "JointModelPX") {
            id = model.addJoint(parent, pinocchio::JointModelPX(), M, name);
        } else if (kind == "JointModelPY") {
            id = model.addJoint(parent, pinocchio::JointModelPY(), M, name);
        } else if (kind == "JointModelPZ") {
            id = model.addJoint(parent, pinocchio::JointModelPZ(), M, name);
        } else if (kind == "JointModelRevoluteUnaligned" || kind == "JointModelPrismaticUnaligned") {
            const std::vector<double>& ax = m.axes[j];
            if (ax.size() != 3) throw std::invalid_argument("qpctrl._step: Model.axes: 3 numbers per joint");
            Eigen::Vector3d axis(ax[0], ax[1], ax[2]);
            if (kind == "JointModelRevoluteUnaligned") {
                id = model.addJoint(parent, pinocchio::JointModelRevoluteUnaligned(axis), M, name);
            } else {
                id = model.addJoint(parent, pinocchio::JointModelPrismaticUnaligned(axis), M, name);
            }
        } else {
            throw std::invalid_argument("qpctrl._step: joint " + std::to_string(j) + " is a " + kind +
                                        " (compiled: revolute and prismatic joints)");
        }
        if (static_cast<int>(id) != j || model.joints[id].idx_q() != m.idx_q[j]) {
            throw std::invalid_argument("qpctrl._step: the joints must come in their model's order");
        }
    }
    for (size_t f = 0; f < m.frame_joints.size(); ++f) {
        const auto joint = static_cast<pinocchio::JointIndex>(m.frame_joints[f]);
        if (m.frame_joints[f] < 0 || m.frame_joints[f] >= njoints) {
            throw std::invalid_argument("qpctrl._step: Model.frame_joints: no joint " +
                                        std::to_string(m.frame_joints[f]));
        }
        const std::string name = "frame_" + std::to_string(frames.size());
        frames.push_back(model.addFrame(pinocchio::Frame(
            name, joint, se3(m.frame_placements[f], "frame_placements"), pinocchio::OP_FRAME)));
    }
}

}  // namespace qpctrl_step
