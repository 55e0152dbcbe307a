// One controller step of deburr's force-feedback MPC in one native call (the Python reference is
// deburr.control.mpc.ForceFeedbackMPC with OCPConfig(backend="python")):
//   the contact on/off and its anchor from the measured state, the per-node references (the tip
//   reference moved along the axis to f_ref / K beyond the anchor), the phase weights (only when
//   given), the friction cone's rows about the normal (on in contact, off in free motion), the warm
//   start shifted by the time since the last accepted solution, the CSQP solve and the verdict on its
//   result (finite, torque within reject_ratio x the limits). The whole-body collision slots are set
//   apart (set_collision_slots), when the controller's choice of pairs changes.
// A rejected solution leaves no trace: the next step warm-starts from the last accepted one (shifted by
// the time since it) and the solver's ADMM duals go back to that solve's.
// The parameters live in the native models; Python passes arrays and reads the solution back.
#pragma once

#include <memory>
#include <vector>

#include <mim_solvers/csqp.hpp>

#include "soft_contact.hpp"

namespace deburr {

// Columns of the per-node weight matrix W (N+1, 9) of ControllerStep::set_weights (deburr.ocp.phases.WEIGHT_COLUMNS).
// Row k holds the weights node k uses: running rates on the running nodes, the terminal weights on the last row
// (no control and force-rate terms there).
enum WeightColumn {
  W_POSITION = 0,
  W_ORIENTATION = 1,
  W_NORMAL_FORCE = 2,
  W_TANGENTIAL_FORCE = 3,
  W_STATE_Q = 4,
  W_STATE_V = 5,
  W_STATE_LAMBDA = 6,
  W_CONTROL = 7,
  W_FORCE_RATE = 8,
  W_COLUMNS = 9
};

// The bound that stands for "no bound" (deburr.ocp.constraints.BIG; CSQP needs finite numbers)
constexpr double NO_BOUND = 1e10;

// Outcome of ControllerStep::step
enum DualWarmStart { DUALS_KEEP = 0, DUALS_SHIFT = 1, DUALS_RESET = 2 };

enum StepStatus { STEP_OK = 0, STEP_NON_FINITE = 1, STEP_TORQUE_EXCESS = 2 };

class ControllerStep {
 public:
  ControllerStep(const std::vector<std::shared_ptr<SoftContactActionModel>>& models,
                 mim_solvers::SolverCSQP* solver, const Matrix3d& K_active, const Matrix3d& B_active,
                 const VectorXd& torque_limit, double reject_ratio);

  // p_ref (N+1, 3) [m], R_ref (N+1, 9) tip_to_world row-major, f_ref (N+1,) [N], x_ref (N+1, nx), unit n (3,)
  void set_references(const MatrixXd& p_ref, const MatrixXd& R_ref, const VectorXd& f_ref, const MatrixXd& x_ref,
                      const Vector3d& n);
  void set_weights(const MatrixXd& W);
  // the friction cone's mu_c: each step then sets the rows A (the inner pyramid about the step's normal, one row per
  // face, deburr.ocp.constraints.friction_pyramid) and switches them on in contact (ub 0), off in free motion
  // (ub NO_BOUND). Without this call the cone rows keep the bounds and matrix they were given.
  void set_friction_cone(double mu);
  // the pairs of the assignable collision slots (one entry per slot, -1: empty) and their margins eps [m]: the
  // collision sets of every node, and the rows' bounds (eps <= d, or none for an empty slot)
  // eps: (1, slots) the same margins on every node, or (nodes, slots) one row per node
  void set_collision_slots(const Eigen::VectorXi& pairs, const Eigen::MatrixXd& eps);
  std::size_t n_collision_slots() const;
  // contact on (K, B active) or off (zero), the anchor, the normal; pushes the dynamics parameters once
  void set_contact(bool active, const Vector3d& anchor, const Vector3d& n);
  // p(q0) + K^-1 (S lambda0 + B J v0) with the dynamics' current S
  Vector3d anchor_from_measurement(const VectorXd& x) const;
  // The state the controller's model predicts from x (q, v, lambda) under the torques U (rows, each held for h [s]:
  // the commands already committed while the step computes), with the contact on (K, B) or off (zero, and lambda
  // zero) as the step will set it: the latency compensation of deburr.control.mpc (MPCSettings.latency_s).
  // Leaves the dynamics' parameters as the step sets them (the anchor from x).
  VectorXd predict(const VectorXd& x, bool contact, const Vector3d& n, const MatrixXd& U, double h);
  // g(q) - J^T f, the gravity compensation of state x (the cold-start control)
  VectorXd tau_ref(const VectorXd& x) const;

  // The whole step (see the file comment); W with zero rows keeps the weights in place. Returns a StepStatus.
  int step(double t, const VectorXd& x_meas, bool contact, const MatrixXd& p_ref, const MatrixXd& R_ref,
           const VectorXd& f_ref, const MatrixXd& x_ref, const Vector3d& n, const MatrixXd& W, std::size_t max_iters);
  // CSQP from x0 with the warm start (xs_init, us_init); fills the solution fields below
  bool solve(const VectorXd& x0, std::size_t max_iters);
  void reset() { has_prev_ = false; }  // the next step starts cold: the warm start and the duals
  // CSQP's initial ADMM penalty rho at the start of every solve (mim-solvers resets rho to this base value,
  // which its Python API does not expose; its default is 0.1)
  void set_rho_base(double rho);
  double get_rho_base() const;
  bool has_previous() const { return has_prev_; }
  double previous_time() const { return t_prev_; }

  std::size_t N, nx, nu;
  double dt;
  double kappa;
  // CSQP's ADMM duals y at the start of a step: DUALS_KEEP (the solver's own behaviour: the last QP's duals as they
  // are), DUALS_SHIFT (moved on by the nodes elapsed since the kept solution, like the primal warm start),
  // DUALS_RESET (zero)
  int dual_warm_start = 0;
  // a node's calc at the point of its last calc within one solve returns at once (SoftContactDynamics::calc_cache)
  bool calc_cache = true;
  // With a finite time budget (the solver's max_solve_time), a solve does not start an SQP iteration it cannot
  // finish: after each iteration's QP the step compares the time used so far plus iteration_fit x the last
  // iteration's duration with the budget and, when it would pass it, ends the solve after this iteration's line
  // search. mim-solvers checks its budget only before each linearisation and each QP iteration, so an iteration
  // begun just before the budget ran out spent a whole linearisation and stopped at its first QP iteration,
  // throwing that work away past the deadline. 0: off (mim-solvers' own budget alone).
  double iteration_fit = 0.0;
  bool fit_stopped = false;  // the last solve was ended by that rule
  double reject_ratio;
  Matrix3d K_active, B_active;
  VectorXd torque_limit;
  // solution of the last solve
  MatrixXd xs, us;  // (N+1, nx), (N, nu)
  std::size_t iters;
  double qp_iters, kkt, cost, time_ms, excess;
  bool converged;
  Vector3d anchor, n;
  MatrixXd p_ref_used;  // (N+1, 3) the tip reference after the axial shift of the last step
  double cone_mu = 0.0;  // 0: the cone rows are not managed by the step (set_friction_cone)

 private:
  void warm_start(double t, const VectorXd& x0);
  void update_cone(bool contact, const Vector3d& n);
  void restore_duals();  // the duals of the last accepted solve (zero before the first)
  struct Rows {  // one node's constraint: model index, constraint index, its first row of g, its rows
    std::size_t model;
    std::size_t index;
    std::size_t row;
    int ng;
  };
  std::vector<Rows> cone_rows_, collision_rows_;
  std::vector<std::shared_ptr<CollisionSet>> collision_sets_;  // distinct sets of the nodes
  int cone_active_ = -1;  // -1: not set yet
  bool cone_has_n_ = false;
  Vector3d cone_n_;
  std::vector<std::shared_ptr<SoftContactActionModel>> models_;
  mim_solvers::SolverCSQP* solver_;
  std::shared_ptr<SoftContactDynamics> dyn_;
  mutable pinocchio::Data pdata_;
  std::vector<VectorXd> xs_init_, us_init_;
  bool has_prev_ = false;
  double t_prev_ = 0.0;
  MatrixXd xs_prev_, us_prev_;
  std::vector<VectorXd> y_prev_;
  std::shared_ptr<crocoddyl::ActionDataAbstractTpl<double>> predict_data_;  // of models_[0], for predict
};

}  // namespace deburr
