// Implementation and Python bindings of deburr::ControllerStep (see native_step.hpp).
#include "native_step.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <stdexcept>

#include <boost/python.hpp>
#include <eigenpy/eigenpy.hpp>

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>

namespace deburr {

namespace {
// ControllerStep::iteration_fit: called by CSQP after each SQP iteration's QP (before its line search)
class IterationFit : public mim_solvers::CallbackAbstract {
 public:
  std::chrono::steady_clock::time_point t0;
  double budget_ms = 0.0, share = 1.0, last_ms = 0.0;
  bool stopped = false;
  void operator()(crocoddyl::SolverAbstract& solver) override { (*this)(solver, "CSQP"); }
  void operator()(crocoddyl::SolverAbstract& solver, std::string) override {
    const double e = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    const double d = e - last_ms;  // this iteration: the last line search, the linearisation and the QP
    last_ms = e;
    if (!stopped && e + share * d > budget_ms) {
      static_cast<mim_solvers::SolverCSQP&>(solver).set_max_solve_time(0.0);  // the next iteration does not start
      stopped = true;
    }
  }
};

// access to CSQP's protected initial penalty (a member pointer formed in a derived class is legal C++)
struct CSQPAccess : mim_solvers::SolverCSQP {
  static double mim_solvers::SolverCSQP::*rho_base() { return &CSQPAccess::rho_sparse_base_; }
};
}  // namespace

void ControllerStep::set_rho_base(double rho) {
  if (!(rho > 0.0) || !std::isfinite(rho)) throw std::invalid_argument("rho must be a positive number");
  solver_->*CSQPAccess::rho_base() = rho;
}

double ControllerStep::get_rho_base() const { return solver_->*CSQPAccess::rho_base(); }

ControllerStep::ControllerStep(const std::vector<std::shared_ptr<SoftContactActionModel>>& models,
                               mim_solvers::SolverCSQP* solver, const Matrix3d& K_active_, const Matrix3d& B_active_,
                               const VectorXd& torque_limit_, double reject_ratio_)
    : reject_ratio(reject_ratio_),
      K_active(K_active_),
      B_active(B_active_),
      torque_limit(torque_limit_),
      models_(models),
      solver_(solver),
      pdata_(models.at(0)->get_dynamics()->model) {
  if (models.size() < 2) throw std::invalid_argument("ControllerStep needs N + 1 >= 2 models");
  if (solver == nullptr) throw std::invalid_argument("ControllerStep needs a solver");
  dyn_ = models[0]->get_dynamics();
  for (const auto& m : models)
    if (m->get_dynamics() != dyn_) throw std::invalid_argument("the models of one problem share one dynamics");
  if (solver->get_problem()->get_T() + 1 != models.size())
    throw std::invalid_argument("the solver's problem has another number of nodes");
  N = models.size() - 1;
  nx = dyn_->nx;
  nu = dyn_->nv;
  dt = models[0]->get_dt();
  kappa = dyn_->kappa;
  anchor = dyn_->anchor;
  n = dyn_->n;
  if (torque_limit.size() != static_cast<long>(nu)) throw std::invalid_argument("torque_limit must have nu entries");
  xs = MatrixXd::Zero(N + 1, nx);
  us = MatrixXd::Zero(N, nu);
  p_ref_used = MatrixXd::Zero(N + 1, 3);
  xs_init_.assign(N + 1, VectorXd::Zero(nx));
  us_init_.assign(N, VectorXd::Zero(nu));
  // the rows of the friction cone and of the collision constraint on every node, and the distinct collision sets
  for (std::size_t k = 0; k <= N; ++k) {
    const std::vector<ConstraintTerm>& cons = models_[k]->get_constraints();
    for (std::size_t i = 0; i < cons.size(); ++i) {
      const Rows r{k, i, models_[k]->constraint_row(i), cons[i].ng};
      if (cons[i].kind == CON_FRICTION_CONE) cone_rows_.push_back(r);
      if (cons[i].kind == CON_COLLISION) {
        collision_rows_.push_back(r);
        const std::shared_ptr<CollisionSet>& cs = models_[k]->get_collision();
        if (std::find(collision_sets_.begin(), collision_sets_.end(), cs) == collision_sets_.end())
          collision_sets_.push_back(cs);
      }
    }
  }
  for (const auto& cs : collision_sets_)
    if (cs->size() - cs->n_fixed != collision_sets_[0]->size() - collision_sets_[0]->n_fixed ||
        cs->n_fixed != collision_sets_[0]->n_fixed)
      throw std::invalid_argument("the nodes' collision sets differ in their fixed pairs or slots");
  y_prev_.clear();
  iters = 0;
  qp_iters = kkt = cost = time_ms = excess = 0.0;
  converged = false;
}

void ControllerStep::set_references(const MatrixXd& p_ref, const MatrixXd& R_ref, const VectorXd& f_ref,
                                    const MatrixXd& x_ref, const Vector3d& n_) {
  const long M = static_cast<long>(N + 1);
  if (p_ref.rows() != M || p_ref.cols() != 3) throw std::invalid_argument("p_ref must be (N+1, 3)");
  if (R_ref.rows() != M || R_ref.cols() != 9) throw std::invalid_argument("R_ref must be (N+1, 9), row-major");
  if (f_ref.size() != M) throw std::invalid_argument("f_ref must be (N+1,)");
  if (x_ref.rows() != M || x_ref.cols() != static_cast<long>(nx)) throw std::invalid_argument("x_ref must be (N+1, nx)");
  if (!(p_ref.allFinite() && R_ref.allFinite() && f_ref.allFinite() && x_ref.allFinite() && n_.allFinite()))
    throw std::invalid_argument("references must be finite");
  for (std::size_t k = 0; k <= N; ++k) {
    for (CostTerm& c : models_[k]->mutable_costs()) {
      switch (c.kind) {
        case COST_POSITION:
          c.p_ref = p_ref.row(k).transpose();
          break;
        case COST_ORIENTATION:
          for (int r = 0; r < 3; ++r)
            for (int j = 0; j < 3; ++j) c.R_ref(r, j) = R_ref(k, 3 * r + j);
          break;
        case COST_NORMAL_FORCE:
          c.n = n_;
          c.f_ref = f_ref[k];
          break;
        case COST_TANGENTIAL_FORCE:
          c.n = n_;
          break;
        case COST_STATE:
          c.x_ref = x_ref.row(k).transpose();
          break;
        default:
          break;  // terms without a per-node reference of the task
      }
    }
  }
}

void ControllerStep::set_weights(const MatrixXd& W) {
  if (W.rows() != static_cast<long>(N + 1) || W.cols() != W_COLUMNS)
    throw std::invalid_argument("weights must be (N+1, 9)");
  if (!W.allFinite() || (W.array() < 0.0).any()) throw std::invalid_argument("weights must be finite and >= 0");
  const int nq = dyn_->nq, nv = dyn_->nv;
  for (std::size_t k = 0; k <= N; ++k) {
    for (CostTerm& c : models_[k]->mutable_costs()) {
      switch (c.kind) {
        case COST_POSITION:
          c.weight.setConstant(W(k, W_POSITION));
          break;
        case COST_ORIENTATION:
          c.weight.setConstant(W(k, W_ORIENTATION));
          break;
        case COST_NORMAL_FORCE:
          c.weight.setConstant(W(k, W_NORMAL_FORCE));
          break;
        case COST_TANGENTIAL_FORCE:
          c.weight.setConstant(W(k, W_TANGENTIAL_FORCE));
          break;
        case COST_STATE:
          c.weight.head(nq).setConstant(W(k, W_STATE_Q));
          c.weight.segment(nq, nv).setConstant(W(k, W_STATE_V));
          c.weight.tail(dyn_->m).setConstant(W(k, W_STATE_LAMBDA));
          break;
        case COST_GRAVITY_CONTROL:
          c.weight.setConstant(W(k, W_CONTROL));
          break;
        case COST_FORCE_RATE:
          c.weight.setConstant(W(k, W_FORCE_RATE));
          break;
        default:
          break;
      }
    }
  }
}

void ControllerStep::set_friction_cone(double mu) {
  if (!(mu > 0.0) || !std::isfinite(mu)) throw std::invalid_argument("friction-cone mu must be a positive number");
  if (cone_rows_.empty()) throw std::invalid_argument("these models carry no friction-cone constraint");
  cone_mu = mu;
  cone_active_ = -1;
  cone_has_n_ = false;
}

namespace {
// rows (faces, 3) of the inner friction pyramid A f <= 0 about n (deburr.ocp.constraints.friction_pyramid)
MatrixXd friction_pyramid(const Vector3d& n_in, double mu, int faces) {
  const Vector3d n = n_in / n_in.norm();
  Eigen::Index i_min = 0;
  n.cwiseAbs().minCoeff(&i_min);  // the first smallest entry, as numpy's argmin
  Vector3d e = Vector3d::Zero();
  e[i_min] = 1.0;
  Vector3d t1 = e - n * n.dot(e);
  t1 /= t1.norm();
  const Vector3d t2 = n.cross(t1);
  const double pi = 3.14159265358979323846;
  const double c = mu * std::cos(pi / faces);
  MatrixXd A(faces, 3);
  for (int i = 0; i < faces; ++i) {
    const double ang = 2.0 * pi * i / faces;
    A.row(i) = (std::cos(ang) * t1 + std::sin(ang) * t2 - c * n).transpose();
  }
  return A;
}
}  // namespace

void ControllerStep::update_cone(bool contact, const Vector3d& n_) {
  if (!(cone_mu > 0.0)) return;
  if (!cone_has_n_ || n_ != cone_n_) {
    cone_n_ = n_;
    cone_has_n_ = true;
    for (const Rows& r : cone_rows_)
      models_[r.model]->set_constraint_matrix(r.index, friction_pyramid(n_, cone_mu, r.ng));
  }
  const int active = contact ? 1 : 0;
  if (active == cone_active_) return;
  cone_active_ = active;
  for (const Rows& r : cone_rows_)
    for (int j = 0; j < r.ng; ++j) models_[r.model]->set_bound(r.row + j, -NO_BOUND, contact ? 0.0 : NO_BOUND);
}

std::size_t ControllerStep::n_collision_slots() const {
  return collision_sets_.empty() ? 0 : collision_sets_[0]->size() - collision_sets_[0]->n_fixed;
}

void ControllerStep::set_collision_slots(const Eigen::VectorXi& pairs, const Eigen::MatrixXd& eps) {
  const std::size_t n = n_collision_slots();
  if (n == 0) throw std::invalid_argument("these models have no assignable collision slots");
  const bool per_node = eps.rows() > 1;
  if (pairs.size() != static_cast<long>(n) || eps.cols() != static_cast<long>(n) ||
      (per_node && eps.rows() != static_cast<long>(models_.size())))
    throw std::invalid_argument(
        "set_collision_slots needs one pair index (-1: empty) per slot and one row of eps per slot (or one row per node)");
  if (!eps.allFinite()) throw std::invalid_argument("collision eps must be finite");
  const std::size_t n_fixed = collision_sets_[0]->n_fixed;
  for (const auto& cs : collision_sets_) {
    for (std::size_t j = 0; j < n; ++j) {
      if (pairs[j] < 0)
        cs->clear_slot(n_fixed + j);
      else
        cs->assign_slot(n_fixed + j, static_cast<std::size_t>(pairs[j]));
    }
  }
  for (const Rows& r : collision_rows_) {
    const long row = per_node ? static_cast<long>(r.model) : 0;
    for (std::size_t j = 0; j < n; ++j)
      models_[r.model]->set_bound(r.row + n_fixed + j, pairs[j] < 0 ? -NO_BOUND : eps(row, static_cast<long>(j)),
                                  NO_BOUND);
  }
}

void ControllerStep::set_contact(bool active, const Vector3d& anchor_, const Vector3d& n_) {
  anchor = anchor_;
  n = n_;
  if (active)
    dyn_->set_params(K_active, B_active, kappa, n, anchor);
  else
    dyn_->set_params(Matrix3d::Zero(), Matrix3d::Zero(), kappa, n, anchor);
}

Vector3d ControllerStep::anchor_from_measurement(const VectorXd& x) const {
  const SoftContactDynamics& dyn = *dyn_;
  const VectorXd q = x.head(dyn.nq), v = x.segment(dyn.nq, dyn.nv);
  pinocchio::forwardKinematics(dyn.model, pdata_, q, v);
  pinocchio::updateFramePlacement(dyn.model, pdata_, dyn.frame_id);
  const Vector3d p = pdata_.oMf[dyn.frame_id].translation();
  const Vector3d vlin = pinocchio::getFrameVelocity(dyn.model, pdata_, dyn.frame_id, pinocchio::LOCAL_WORLD_ALIGNED).linear();
  const Vector3d f0 = dyn.S * x.tail(dyn.m);
  return p + K_active.lu().solve(f0 + B_active * vlin);
}

VectorXd ControllerStep::tau_ref(const VectorXd& x) const {
  const SoftContactDynamics& dyn = *dyn_;
  const VectorXd q = x.head(dyn.nq);
  const Vector3d f = dyn.S * x.tail(dyn.m);
  pinocchio::computeJointJacobians(dyn.model, pdata_, q);
  pinocchio::updateFramePlacement(dyn.model, pdata_, dyn.frame_id);
  Matrix6x J = Matrix6x::Zero(6, dyn.nv);
  pinocchio::getFrameJacobian(dyn.model, pdata_, dyn.frame_id, pinocchio::LOCAL_WORLD_ALIGNED, J);
  const VectorXd g = pinocchio::computeGeneralizedGravity(dyn.model, pdata_, q);
  return g - J.topRows<3>().transpose() * f - dyn.tau_ext;
}

VectorXd ControllerStep::predict(const VectorXd& x, bool contact, const Vector3d& n_, const MatrixXd& U, double h) {
  if (x.size() != static_cast<long>(nx) || !x.allFinite())
    throw std::invalid_argument("predict: x must be nx finite numbers (q, v, lambda)");
  if (U.cols() != static_cast<long>(nu) || !U.allFinite())
    throw std::invalid_argument("predict: U must be (steps, nu) finite torques");
  if (!(h >= 0.0) || !std::isfinite(h)) throw std::invalid_argument("predict: h must be a number >= 0");
  const double nn = n_.norm();
  if (!(nn > 1e-9)) throw std::invalid_argument("predict: n must be a non-zero 3-vector");
  VectorXd xk = x;
  if (contact) {
    set_contact(true, anchor_from_measurement(x), n_ / nn);
  } else {
    set_contact(false, anchor, n_ / nn);
    xk.tail(dyn_->m).setZero();
  }
  if (!predict_data_) predict_data_ = models_[0]->createData();
  for (long i = 0; i < U.rows(); ++i) xk = models_[0]->integrate(predict_data_, xk, U.row(i).transpose(), h);
  return xk;
}

void ControllerStep::warm_start(double t, const VectorXd& x0) {
  if (!has_prev_) {
    const VectorXd u0 = tau_ref(x0);
    for (auto& x : xs_init_) x = x0;
    for (auto& u : us_init_) u = u0;
    return;
  }
  // the kept solution moved on by (t - t_prev) / dt nodes: linear interpolation along the nodes, last node held
  const double shift = std::max(t - t_prev_, 0.0) / dt;
  auto interp = [shift](const MatrixXd& rows, std::size_t k, VectorXd& out) {
    const long last = rows.rows() - 1;
    const double ks = static_cast<double>(k) + shift;
    const double fl = std::floor(ks);
    const long k0 = std::min(static_cast<long>(fl), last);
    const long k1 = std::min(k0 + 1, last);
    const double a = ks - fl;
    out = (1.0 - a) * rows.row(k0).transpose() + a * rows.row(k1).transpose();
  };
  for (std::size_t k = 0; k <= N; ++k) interp(xs_prev_, k, xs_init_[k]);
  for (std::size_t k = 0; k < N; ++k) interp(us_prev_, k, us_init_[k]);
  xs_init_[0] = x0;
  if (dual_warm_start == DUALS_SHIFT && y_prev_.size() == N + 1) {
    // running nodes by whole nodes (rounded shift), the last running node held; the terminal node's kept
    const long s = std::lround(shift);
    std::vector<VectorXd>& y = solver_->y_;
    for (std::size_t k = 0; k < N; ++k) {
      const std::size_t src = std::min<std::size_t>(k + static_cast<std::size_t>(std::max(s, 0L)), N - 1);
      if (y[k].size() == y_prev_[src].size()) y[k] = y_prev_[src];
    }
    if (y[N].size() == y_prev_[N].size()) y[N] = y_prev_[N];
  }
}

void ControllerStep::restore_duals() {
  std::vector<VectorXd>& y = solver_->y_;
  if (has_prev_ && y_prev_.size() == y.size()) {
    for (std::size_t k = 0; k < y.size(); ++k)
      if (y[k].size() == y_prev_[k].size()) y[k] = y_prev_[k];
  } else {
    for (VectorXd& yk : y) yk.setZero();  // the solver's own start
  }
}

bool ControllerStep::solve(const VectorXd& x0, std::size_t max_iters) {
  solver_->get_problem()->set_x0(x0);
  xs_init_[0] = x0;
  const auto t0 = std::chrono::steady_clock::now();
  {
    // the nodes skip a calc at the point of their last one within this solve (SoftContactDynamics::calc_cache)
    struct CalcCache {
      SoftContactDynamics& dyn;
      CalcCache(SoftContactDynamics& d, bool on) : dyn(d) {
        ++dyn.epoch;
        dyn.calc_cache = on;
      }
      ~CalcCache() { dyn.calc_cache = false; }
    } cache(*dyn_, calc_cache);
    const double budget_s = solver_->get_max_solve_time();
    fit_stopped = false;
    if (iteration_fit > 0.0 && std::isfinite(budget_s) && max_iters > 1) {
      // the rule as one more callback for this solve; the solver's own callbacks and budget are put back after it
      struct Fit {
        mim_solvers::SolverCSQP& s;
        const std::vector<std::shared_ptr<mim_solvers::CallbackAbstract>> kept;
        const double budget_s;
        Fit(mim_solvers::SolverCSQP& s_, std::shared_ptr<IterationFit> cb, double b)
            : s(s_), kept(s_.getCallbacks()), budget_s(b) {
          std::vector<std::shared_ptr<mim_solvers::CallbackAbstract>> with = kept;
          with.push_back(cb);
          s.setCallbacks(with);
        }
        ~Fit() {
          s.setCallbacks(kept);
          s.set_max_solve_time(budget_s);
        }
      };
      auto cb = std::make_shared<IterationFit>();
      cb->budget_ms = 1e3 * budget_s;
      cb->share = iteration_fit;
      Fit fit(*solver_, cb, budget_s);
      cb->t0 = t0;
      converged = solver_->solve(xs_init_, us_init_, max_iters, false);
      fit_stopped = cb->stopped;
    } else {
      converged = solver_->solve(xs_init_, us_init_, max_iters, false);
    }
  }
  time_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  const std::vector<VectorXd>& sx = solver_->get_xs();
  const std::vector<VectorXd>& su = solver_->get_us();
  for (std::size_t k = 0; k <= N; ++k) xs.row(k) = sx[k].transpose();
  for (std::size_t k = 0; k < N; ++k) us.row(k) = su[k].transpose();
  iters = solver_->get_iter();
  qp_iters = solver_->get_qp_iters();
  kkt = solver_->get_KKT();
  cost = solver_->get_cost();
  return converged;
}

int ControllerStep::step(double t, const VectorXd& x_meas, bool contact, const MatrixXd& p_ref, const MatrixXd& R_ref,
                         const VectorXd& f_ref, const MatrixXd& x_ref, const Vector3d& n_, const MatrixXd& W,
                         std::size_t max_iters) {
  if (x_meas.size() != static_cast<long>(nx) || !x_meas.allFinite())
    throw std::invalid_argument("x_meas must be nx finite numbers (q, v, lambda)");
  const double nn = n_.norm();
  if (!(nn > 1e-9)) throw std::invalid_argument("n must be a non-zero 3-vector");
  const Vector3d nu_ = n_ / nn;
  const int m = dyn_->m;
  VectorXd x0 = x_meas;
  p_ref_used = p_ref;
  if (contact) {
    // anchor with the dynamics' current S, as the Python reference does, then the new normal
    const Vector3d p_c = anchor_from_measurement(x_meas);
    set_contact(true, p_c, nu_);
    // along the axis the spring model needs the tip f_ref / K beyond its anchor to press with f_ref
    const double k_n = nu_.dot(K_active * nu_);
    const double a_c = nu_.dot(p_c);
    for (std::size_t k = 0; k <= N; ++k) {
      const Vector3d p = p_ref.row(k).transpose();
      p_ref_used.row(k) = (p - nu_ * nu_.dot(p) + nu_ * (a_c - f_ref[k] / k_n)).transpose();
    }
  } else {
    set_contact(false, anchor, nu_);
    x0.tail(m).setZero();
  }
  set_references(p_ref_used, R_ref, f_ref, x_ref, nu_);
  if (W.rows() > 0) set_weights(W);
  update_cone(contact, nu_);
  // a cold start (the first step, or after reset()) starts the duals at zero too: the solver keeps its last QP's
  // duals between solves, which after reset() belong to a problem long gone
  if (dual_warm_start == DUALS_RESET || !has_prev_)
    for (VectorXd& y : solver_->y_) y.setZero();
  warm_start(t, x0);
  // a rejected solution is not kept: the next step starts again from the last accepted one and its duals
  try {
    solve(x0, max_iters);
  } catch (...) {
    restore_duals();
    throw;
  }
  if (!(xs.allFinite() && us.allFinite())) {
    restore_duals();
    excess = std::numeric_limits<double>::quiet_NaN();
    return STEP_NON_FINITE;
  }
  excess = (us.array().abs().rowwise() / torque_limit.transpose().array()).maxCoeff();
  if (excess > reject_ratio) {
    restore_duals();
    return STEP_TORQUE_EXCESS;
  }
  has_prev_ = true;
  t_prev_ = t;
  xs_prev_ = xs;
  us_prev_ = us;
  y_prev_ = solver_->y_;
  return STEP_OK;
}

}  // namespace deburr

// ---------------------------------------------------------------------------------------------------
namespace bp = boost::python;
using namespace deburr;

namespace {

std::shared_ptr<ControllerStep> make_step(const bp::object& models, bp::object solver, const Eigen::Matrix3d& K,
                                          const Eigen::Matrix3d& B, const Eigen::VectorXd& torque_limit,
                                          double reject_ratio) {
  std::vector<std::shared_ptr<SoftContactActionModel>> ms;
  const long n = bp::len(models);
  for (long i = 0; i < n; ++i) ms.push_back(bp::extract<std::shared_ptr<SoftContactActionModel>>(models[i]));
  mim_solvers::SolverCSQP& s = bp::extract<mim_solvers::SolverCSQP&>(solver);
  return std::make_shared<ControllerStep>(ms, &s, K, B, torque_limit, reject_ratio);
}

void set_csqp_rho_base(bp::object solver, double rho) {
  mim_solvers::SolverCSQP& s = bp::extract<mim_solvers::SolverCSQP&>(solver);
  if (!(rho > 0.0) || !std::isfinite(rho)) throw std::invalid_argument("rho must be a positive number");
  s.*CSQPAccess::rho_base() = rho;
}
double get_csqp_rho_base(bp::object solver) {
  mim_solvers::SolverCSQP& s = bp::extract<mim_solvers::SolverCSQP&>(solver);
  return s.*CSQPAccess::rho_base();
}

Eigen::MatrixXd st_xs(const ControllerStep& s) { return s.xs; }
Eigen::MatrixXd st_us(const ControllerStep& s) { return s.us; }
Eigen::MatrixXd st_pref(const ControllerStep& s) { return s.p_ref_used; }
Eigen::Vector3d st_anchor(const ControllerStep& s) { return s.anchor; }
Eigen::Vector3d st_n(const ControllerStep& s) { return s.n; }

}  // namespace

namespace deburr {
void expose_controller_step() {
  bp::def("set_csqp_rho_base", &set_csqp_rho_base, bp::args("solver", "rho"),
          "Set the ADMM penalty rho a mim_solvers SolverCSQP starts every solve from (its default: 0.1).");
  bp::def("get_csqp_rho_base", &get_csqp_rho_base, bp::args("solver"));
  bp::scope().attr("DUALS_KEEP") = static_cast<int>(DUALS_KEEP);
  bp::scope().attr("DUALS_SHIFT") = static_cast<int>(DUALS_SHIFT);
  bp::scope().attr("DUALS_RESET") = static_cast<int>(DUALS_RESET);
  bp::scope().attr("STEP_OK") = static_cast<int>(STEP_OK);
  bp::scope().attr("STEP_NON_FINITE") = static_cast<int>(STEP_NON_FINITE);
  bp::scope().attr("STEP_TORQUE_EXCESS") = static_cast<int>(STEP_TORQUE_EXCESS);
  bp::scope().attr("NO_BOUND") = NO_BOUND;
  bp::scope().attr("WEIGHT_COLUMNS") = static_cast<int>(W_COLUMNS);
  // the solver object is kept alive by the Python owner (deburr.ocp.builder.OCP holds both)
  bp::class_<ControllerStep, std::shared_ptr<ControllerStep>, boost::noncopyable>(
      "ControllerStep", "One controller step (references, weights, contact, warm start, CSQP solve) in one call.",
      bp::no_init)
      .def("__init__", bp::make_constructor(&make_step, bp::default_call_policies(),
                                            bp::args("models", "solver", "K_active", "B_active", "torque_limit",
                                                     "reject_ratio")))
      .def("step", &ControllerStep::step,
           bp::args("self", "t", "x_meas", "contact", "p_ref", "R_ref", "f_ref", "x_ref", "n", "W", "max_iters"))
      .def("set_references", &ControllerStep::set_references, bp::args("self", "p_ref", "R_ref", "f_ref", "x_ref", "n"))
      .def("set_weights", &ControllerStep::set_weights, bp::args("self", "W"))
      .def("set_friction_cone", &ControllerStep::set_friction_cone, bp::args("self", "mu"))
      .def("set_collision_slots", &ControllerStep::set_collision_slots, bp::args("self", "pairs", "eps"))
      .add_property("n_collision_slots", &ControllerStep::n_collision_slots)
      .def_readonly("cone_mu", &ControllerStep::cone_mu)
      .def_readwrite("reject_ratio", &ControllerStep::reject_ratio)
      .add_property("previous_time", &ControllerStep::previous_time)
      .def("set_contact", &ControllerStep::set_contact, bp::args("self", "active", "anchor", "n"))
      .def("anchor_from_measurement", &ControllerStep::anchor_from_measurement, bp::args("self", "x"))
      .def("tau_ref", &ControllerStep::tau_ref, bp::args("self", "x"))
      .def("predict", &ControllerStep::predict, bp::args("self", "x", "contact", "n", "U", "h"))
      .def("reset", &ControllerStep::reset, bp::args("self"))
      .add_property("rho_base", &ControllerStep::get_rho_base, &ControllerStep::set_rho_base)
      .def_readwrite("dual_warm_start", &ControllerStep::dual_warm_start)
      .def_readwrite("calc_cache", &ControllerStep::calc_cache)
      .def_readwrite("iteration_fit", &ControllerStep::iteration_fit)
      .def_readonly("fit_stopped", &ControllerStep::fit_stopped)
      .add_property("has_previous", &ControllerStep::has_previous)
      .add_property("xs", &st_xs)
      .add_property("us", &st_us)
      .add_property("p_ref_used", &st_pref)
      .add_property("anchor", &st_anchor)
      .add_property("n", &st_n)
      .def_readonly("iters", &ControllerStep::iters)
      .def_readonly("qp_iters", &ControllerStep::qp_iters)
      .def_readonly("kkt", &ControllerStep::kkt)
      .def_readonly("cost", &ControllerStep::cost)
      .def_readonly("time_ms", &ControllerStep::time_ms)
      .def_readonly("excess", &ControllerStep::excess)
      .def_readonly("converged", &ControllerStep::converged)
      .def_readonly("N", &ControllerStep::N)
      .def_readonly("dt", &ControllerStep::dt);
}
}  // namespace deburr
