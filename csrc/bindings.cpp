// Python bindings (boost.python + eigenpy) of the native soft-contact action model: module deburr.native._native.
// The classes derive from crocoddyl's ActionModelAbstract / ActionDataAbstract (bp::bases) with std::shared_ptr
// holders, so crocoddyl.ShootingProblem and mim_solvers.SolverCSQP take them like crocoddyl's own models.
#include <stdexcept>

#include <boost/python.hpp>
#include <eigenpy/eigenpy.hpp>

#include "soft_contact.hpp"

namespace deburr {
void expose_controller_step();  // native_step.cpp
void expose_collision_residual();  // collision_residual.cpp
void expose_proximity();  // proximity.cpp
void expose_fast_csqp();  // fast_csqp.cpp
}

namespace bp = boost::python;
using namespace deburr;

namespace {

typedef crocoddyl::ActionDataAbstractTpl<double> ActionDataAbstract;
typedef crocoddyl::ActionModelAbstractTpl<double> ActionModelAbstract;

std::vector<int> to_ints(const bp::object& seq) {
  std::vector<int> out;
  const long n = bp::len(seq);
  for (long i = 0; i < n; ++i) out.push_back(bp::extract<int>(seq[i]));
  return out;
}

std::shared_ptr<SoftContactActionModel> make_model(std::shared_ptr<SoftContactDynamics> dyn, double dt, bool terminal,
                                                   const bp::object& cost_kinds, const bp::object& constraint_kinds,
                                                   const bp::object& collision) {
  std::shared_ptr<CollisionSet> col;
  if (!collision.is_none()) col = bp::extract<std::shared_ptr<CollisionSet>>(collision);
  return std::allocate_shared<SoftContactActionModel>(Eigen::aligned_allocator<SoftContactActionModel>(), dyn, dt,
                                                      terminal, to_ints(cost_kinds), to_ints(constraint_kinds), col);
}

std::shared_ptr<SoftContactActionModel> make_model_dims(std::shared_ptr<SoftContactDynamics> dyn, double dt,
                                                        bool terminal, const bp::object& cost_kinds,
                                                        const bp::object& constraint_kinds,
                                                        const bp::object& collision,
                                                        const bp::object& constraint_dims) {
  std::shared_ptr<CollisionSet> col;
  if (!collision.is_none()) col = bp::extract<std::shared_ptr<CollisionSet>>(collision);
  return std::allocate_shared<SoftContactActionModel>(Eigen::aligned_allocator<SoftContactActionModel>(), dyn, dt,
                                                      terminal, to_ints(cost_kinds), to_ints(constraint_kinds), col,
                                                      to_ints(constraint_dims));
}

void set_constraint_matrix(SoftContactActionModel& self, std::size_t i, const Eigen::MatrixXd& A) {
  self.set_constraint_matrix(i, A);
}

void calc3(SoftContactActionModel& self, const std::shared_ptr<ActionDataAbstract>& data, const Eigen::VectorXd& x,
           const Eigen::VectorXd& u) {
  self.calc(data, x, u);
}
void calc2(SoftContactActionModel& self, const std::shared_ptr<ActionDataAbstract>& data, const Eigen::VectorXd& x) {
  self.calc(data, x);
}
void calcDiff3(SoftContactActionModel& self, const std::shared_ptr<ActionDataAbstract>& data,
               const Eigen::VectorXd& x, const Eigen::VectorXd& u) {
  self.calcDiff(data, x, u);
}
void calcDiff2(SoftContactActionModel& self, const std::shared_ptr<ActionDataAbstract>& data,
               const Eigen::VectorXd& x) {
  self.calcDiff(data, x);
}
std::shared_ptr<ActionDataAbstract> create_data(SoftContactActionModel& self) { return self.createData(); }

void dyn_set_params(SoftContactDynamics& self, const Eigen::Matrix3d& K, const Eigen::Matrix3d& B, double kappa,
                    const Eigen::Vector3d& n, const Eigen::Vector3d& anchor) {
  self.set_params(K, B, kappa, n, anchor);
}
Eigen::MatrixXd dyn_S(const SoftContactDynamics& self) { return self.S; }
Eigen::Matrix3d dyn_K(const SoftContactDynamics& self) { return self.K; }
Eigen::Matrix3d dyn_B(const SoftContactDynamics& self) { return self.B; }
Eigen::Vector3d dyn_n(const SoftContactDynamics& self) { return self.n; }
Eigen::Vector3d dyn_anchor(const SoftContactDynamics& self) { return self.anchor; }
double dyn_kappa(const SoftContactDynamics& self) { return self.kappa; }
Eigen::VectorXd dyn_tau_ext(const SoftContactDynamics& self) { return self.tau_ext; }
void dyn_set_tau_ext(SoftContactDynamics& self, const Eigen::VectorXd& tau) {
  if (tau.size() != self.nv || !tau.allFinite()) throw std::invalid_argument("tau_ext must be a finite (nv,) vector");
  self.tau_ext = tau;
}

// (pair_index, robot_geom, robot_first) of an active slot, None for an empty one
bp::object collision_slot(const CollisionSet& self, std::size_t slot) {
  if (slot >= self.pairs.size()) throw std::invalid_argument("collision slot out of range");
  const CollisionSet::Pair& p = self.pairs[slot];
  if (!p.active) return bp::object();
  return bp::make_tuple(p.pair_index, p.robot_geom, p.robot_first);
}

Eigen::VectorXd data_a(const SoftContactActionData& d) { return d.a; }
Eigen::VectorXd data_lamdot(const SoftContactActionData& d) { return d.lamdot; }
Eigen::Vector3d data_f(const SoftContactActionData& d) { return d.f; }
Eigen::Vector3d data_p(const SoftContactActionData& d) { return d.p; }

double model_dt(const SoftContactActionModel& m) { return m.get_dt(); }
bool model_terminal(const SoftContactActionModel& m) { return m.get_terminal(); }
std::size_t model_nu(const SoftContactActionModel& m) { return m.get_nu(); }
std::size_t model_nr(const SoftContactActionModel& m) { return m.get_nr(); }
std::size_t model_ng(const SoftContactActionModel& m) { return m.get_ng(); }
std::size_t model_nh(const SoftContactActionModel& m) { return m.get_nh(); }
std::size_t model_ng_T(const SoftContactActionModel& m) { return m.get_ng_T(); }
std::size_t model_nh_T(const SoftContactActionModel& m) { return m.get_nh_T(); }
Eigen::VectorXd model_g_lb(const SoftContactActionModel& m) { return m.get_g_lb(); }
Eigen::VectorXd model_g_ub(const SoftContactActionModel& m) { return m.get_g_ub(); }
void model_set_g_lb(SoftContactActionModel& m, const Eigen::VectorXd& lb) { m.set_bounds(lb, m.get_g_ub()); }
void model_set_g_ub(SoftContactActionModel& m, const Eigen::VectorXd& ub) { m.set_bounds(m.get_g_lb(), ub); }
std::shared_ptr<crocoddyl::StateAbstractTpl<double>> model_state(const SoftContactActionModel& m) {
  return m.get_state();
}
std::shared_ptr<SoftContactDynamics> model_dyn(const SoftContactActionModel& m) { return m.get_dynamics(); }

}  // namespace

BOOST_PYTHON_MODULE(_native) {
  // crocoddyl registers ActionModelAbstract / ActionDataAbstract, which the classes below derive from
  bp::import("pinocchio");
  bp::import("crocoddyl");
  eigenpy::enableEigenPy();
  eigenpy::enableEigenPySpecific<Eigen::Matrix<double, 6, Eigen::Dynamic>>();
  eigenpy::enableEigenPySpecific<Eigen::Matrix<double, 3, Eigen::Dynamic>>();

  bp::scope().attr("COST_POSITION") = static_cast<int>(COST_POSITION);
  bp::scope().attr("COST_ORIENTATION") = static_cast<int>(COST_ORIENTATION);
  bp::scope().attr("COST_NORMAL_FORCE") = static_cast<int>(COST_NORMAL_FORCE);
  bp::scope().attr("COST_TANGENTIAL_FORCE") = static_cast<int>(COST_TANGENTIAL_FORCE);
  bp::scope().attr("COST_STATE") = static_cast<int>(COST_STATE);
  bp::scope().attr("COST_GRAVITY_CONTROL") = static_cast<int>(COST_GRAVITY_CONTROL);
  bp::scope().attr("COST_FORCE_RATE") = static_cast<int>(COST_FORCE_RATE);
  bp::scope().attr("CON_TORQUE") = static_cast<int>(CON_TORQUE);
  bp::scope().attr("CON_JOINT") = static_cast<int>(CON_JOINT);
  bp::scope().attr("CON_COLLISION") = static_cast<int>(CON_COLLISION);
  bp::scope().attr("CON_FRICTION_CONE") = static_cast<int>(CON_FRICTION_CONE);

  bp::class_<SoftContactDynamics, std::shared_ptr<SoftContactDynamics>, boost::noncopyable>(
      "SoftContactDynamics", "Soft-contact dynamics description shared by the nodes (parameters set from Python).",
      bp::init<const pinocchio::Model&, std::size_t, int>(bp::args("self", "model", "frame_id", "m")))
      .def("set_params", &dyn_set_params, bp::args("self", "K", "B", "kappa", "n", "anchor"),
           "K [N/m], B [N s/m] in use, kappa [1/s], unit normal n (world), anchor p_c [m] (world).")
      .add_property("S", &dyn_S)
      .add_property("K", &dyn_K)
      .add_property("B", &dyn_B)
      .add_property("n", &dyn_n)
      .add_property("anchor", &dyn_anchor)
      .add_property("kappa", &dyn_kappa)
      .add_property("tau_ext", &dyn_tau_ext, &dyn_set_tau_ext,
                    "(nv,) [N m] known external joint torque added to the controls in the dynamics and the control cost")
      .def_readonly("nx", &SoftContactDynamics::nx)
      .def_readonly("m", &SoftContactDynamics::m)
      .def_readonly("frame_id", &SoftContactDynamics::frame_id)
      .def_readonly("joint_id", &SoftContactDynamics::joint_id);

  bp::class_<CollisionSet, std::shared_ptr<CollisionSet>, boost::noncopyable>(
      "CollisionSet", "Robot-scene collision pairs of a pinocchio GeometryModel (a copy of it).",
      bp::init<const pinocchio::GeometryModel&>(bp::args("self", "geom_model")))
      .def("add_pair", &CollisionSet::add_pair, bp::args("self", "pair_index", "robot_geom", "robot_first"))
      .def("add_slots", &CollisionSet::add_slots, bp::args("self", "n"))
      .def("set_slot", &CollisionSet::set_slot, bp::args("self", "slot", "pair_index", "robot_geom", "robot_first"))
      .def("clear_slot", &CollisionSet::clear_slot, bp::args("self", "slot"))
      .def("set_placement", &CollisionSet::set_placement, bp::args("self", "gid", "placement"),
           "Move scene solid gid (a geometry of the universe) to placement (pinocchio.SE3) in the set's copy.")
      .def("slot", &collision_slot, bp::args("self", "slot"))
      .def("__len__", &CollisionSet::size);

  bp::class_<SoftContactActionModel, std::shared_ptr<SoftContactActionModel>, bp::bases<ActionModelAbstract>,
             boost::noncopyable>("SoftContactActionModel",
                                 "Integrated soft-contact action model (native twin of the Python reference).",
                                 bp::no_init)
      .def("__init__", bp::make_constructor(&make_model, bp::default_call_policies(),
                                            bp::args("dynamics", "dt", "terminal", "cost_kinds", "constraint_kinds",
                                                     "collision")))
      .def("__init__", bp::make_constructor(&make_model_dims, bp::default_call_policies(),
                                            bp::args("dynamics", "dt", "terminal", "cost_kinds", "constraint_kinds",
                                                     "collision", "constraint_dims")))
      .def("set_constraint_matrix", &set_constraint_matrix, bp::args("self", "i", "A"),
           "Rows A (ng, m) of friction-cone constraint i: g = A lambda.")
      .def("calc", &calc3, bp::args("self", "data", "x", "u"))
      .def("calc", &calc2, bp::args("self", "data", "x"))
      .def("calcDiff", &calcDiff3, bp::args("self", "data", "x", "u"))
      .def("calcDiff", &calcDiff2, bp::args("self", "data", "x"))
      .def("createData", &create_data, bp::args("self"))
      .def("set_cost_params", &SoftContactActionModel::set_cost_params, bp::args("self", "i", "weight", "ref"))
      .def("set_bounds", &SoftContactActionModel::set_bounds, bp::args("self", "lb", "ub"))
      .add_property("nu", &model_nu)
      .add_property("nr", &model_nr)
      .add_property("ng", &model_ng)
      .add_property("nh", &model_nh)
      .add_property("ng_T", &model_ng_T)
      .add_property("nh_T", &model_nh_T)
      .add_property("g_lb", &model_g_lb, &model_set_g_lb)
      .add_property("g_ub", &model_g_ub, &model_set_g_ub)
      .add_property("state", &model_state)
      .add_property("dt", &model_dt)
      .add_property("terminal", &model_terminal)
      .add_property("dynamics", &model_dyn);

  bp::class_<SoftContactActionData, std::shared_ptr<SoftContactActionData>, bp::bases<ActionDataAbstract>,
             boost::noncopyable>("SoftContactActionData", bp::no_init)
      .add_property("a", &data_a)
      .add_property("lamdot", &data_lamdot)
      .add_property("f", &data_f)
      .add_property("p", &data_p);

  expose_controller_step();
  expose_collision_residual();
  expose_proximity();
  expose_fast_csqp();
}
