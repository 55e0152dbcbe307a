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
// the line search) is CSQP's own code. Other sizes, several threads or QP callbacks run CSQP's own computeDirection.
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
