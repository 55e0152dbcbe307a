// deburr::FastCSQP: mim-solvers' CSQP with the ADMM iterations of its QP in fixed-size kernels.
//
// CSQP solves each SQP iteration's QP by ADMM: a backward pass that factorises (backwardPass, after each change of
// rho; and backwardPass_without_constraints for the unconstrained initial guess), then per QP iteration a backward
// pass that reuses the factorisation (backwardPass_without_rho_update), a forward pass and the update of the ADMM
// variables (update_lagrangian_parameters), all written for any problem size with dynamic Eigen matrices. For the
// controller's sizes (a state tangent of 14, 15 or 17 and 7 torques) those small dynamic products cost more in
// call and loop overhead than in arithmetic, and the constraint Jacobians are mostly zero (torque rows have no
// state columns, joint and collision rows no control columns). FastCSQP runs the same passes with
// compile-time sizes and only the non-zero constraint rows; everything else (the linearisation, the gains of a
// factorising pass (computeGains: the Cholesky factorisation and its failure), rho's updates, the stopping tests,
// the line search) is CSQP's own code. Other sizes or QP callbacks run CSQP's own computeDirection; with several
// threads the problem's calc / calcDiff and CSQP's line search run in parallel as usual and the QP's passes
// (sequential over the nodes) run here.
//
// One change of behaviour, off by default: min_qp_iters. CSQP ends a QP when the solve's time budget is spent, the
// first SQP iteration's QP too, even before its first ADMM iteration, and then returns the warm start untouched (a
// plan that ignores the measurement, after a whole linearisation). With min_qp_iters = n > 0 the first SQP iteration
// of a solve runs at least n QP iterations whatever the budget, so every solve that starts its first SQP iteration
// answers its initial state (CSQP's check before the first linearisation stays: a budget spent before the solve
// began still ends it at once; the controller never gives less than a fifth of its period).
//
// The same algorithm and the same terms, summed in another order (and skipping the zero ones), so the iterates equal
// CSQP's up to rounding: tests/native/test_fast_csqp.py holds them to 1e-9 over whole solves.
#pragma once

#include <memory>
#include <vector>

#include <Eigen/Core>
#include <mim_solvers/csqp.hpp>

namespace deburr {

class FastCSQP : public mim_solvers::SolverCSQP {
 public:
  EIGEN_MAKE_ALIGNED_OPERATOR_NEW
  explicit FastCSQP(std::shared_ptr<crocoddyl::ShootingProblem> problem);

  void computeDirection(const bool recalcDiff) override;

  // whether the last computeDirection ran the fixed-size kernels (false: CSQP's own)
  bool used_fixed_size() const { return used_fixed_; }
  // QP iterations the first SQP iteration of a solve runs whatever the time budget (0: CSQP's rule, the budget alone)
  std::size_t get_min_qp_iters() const { return min_qp_iters_; }
  void set_min_qp_iters(std::size_t n) { min_qp_iters_ = n; }
  // the state tangent sizes with fixed-size kernels (the control size is 7)
  static bool supports(std::size_t ndx, std::size_t nu);

 private:
  template <int NX>
  void direction();
  template <int NX>
  void detect();  // the non-zero constraint rows and the columns they touch, per node
  template <int NX>
  void factorise(bool constrained);  // backwardPass (constrained) / backwardPass_without_constraints
  template <int NX>
  void backward();
  template <int NX>
  void rollout(std::vector<Eigen::VectorXd>& dx, std::vector<Eigen::VectorXd>& du);  // forwardPass(_without_constraints)
  template <int NX>
  void update_lagrangian(int iter);

  bool used_fixed_ = false;
  std::size_t min_qp_iters_ = 0;
  // per node (T + 1): Vxx[t+1] fs[t+1] (running nodes), transposed constraint Jacobians and their non-zero rows
  std::vector<Eigen::VectorXd> vxx_fs_;
  std::vector<Eigen::MatrixXd> GxT_, GuT_;  // (ndx, ng), (nu, ng)
  std::vector<std::vector<int>> rows_x_, rows_u_;
  std::vector<int> lead_;  // per node: the leading columns of Gx that hold all its non-zeros (<= ndx)
  std::vector<Eigen::MatrixXd> Qinv_;  // Quu^-1 of the last factorisation (nu, nu)
  std::vector<Eigen::VectorXd> cdx_, dual_;  // G dx~ + G du~, y - rho z (ng)
  std::vector<int> both_;  // rows with a state and a control part (scratch)
  Eigen::VectorXd tmp_vx_;
};

}  // namespace deburr
