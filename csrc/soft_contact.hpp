// Native (C++) soft-contact action model of deburr, the same model as the Python reference
// deburr.contact.action.SoftContactActionModel (with deburr.contact.soft, deburr.ocp.residuals and
// deburr.ocp.constraints): semi-implicit Euler over the force-feedback dynamics
//   a = M^-1 (tau - h + J^T f),  f = S lambda,
//   lambda_dot = S^T (-K J v - B (J a + Jdot v)) - kappa (lambda - lambda_s),
// Gauss-Newton costs dt * 0.5 sum w r^2 on a running node (the running cost integrated over the
// node, Crocoddyl's convention), 0.5 sum w r^2 on the terminal node, and inequality constraints for CSQP.
// Every formula below mirrors one line of the Python reference; a test holds them equal.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <pinocchio/multibody.hpp>
#include <pinocchio/geometry.hpp>

#include <crocoddyl/core/action-base.hpp>
#include <crocoddyl/core/states/euclidean.hpp>

namespace deburr {

typedef Eigen::VectorXd VectorXd;
typedef Eigen::MatrixXd MatrixXd;
typedef Eigen::Vector3d Vector3d;
typedef Eigen::Matrix3d Matrix3d;
typedef Eigen::Matrix<double, 6, Eigen::Dynamic> Matrix6x;
typedef Eigen::Matrix<double, 3, Eigen::Dynamic> Matrix3x;

// Cost term kinds (residuals of deburr.ocp.residuals)
enum CostKind {
  COST_POSITION = 0,          // p(q) - p_ref [m]
  COST_ORIENTATION = 1,       // log3(R_ref^T R(q)) [rad]
  COST_NORMAL_FORCE = 2,      // n^T f - f_ref [N]
  COST_TANGENTIAL_FORCE = 3,  // (I - n n^T) f [N]
  COST_STATE = 4,             // x - x_ref
  COST_GRAVITY_CONTROL = 5,   // u - (g(q) - J^T f) [N m]
  COST_FORCE_RATE = 6         // lambda_dot [N/s] (the model's force derivative; running nodes only)
};

// Constraint kinds (deburr.ocp.constraints)
enum ConstraintKind {
  CON_TORQUE = 0,     // tau
  CON_JOINT = 1,      // q
  CON_COLLISION = 2,  // signed distances d_ij(q)
  CON_FRICTION_CONE = 3  // linearised friction pyramid A lambda on the predicted force (3D model)
};

// The continuous soft-contact dynamics' fixed description and its parameters (shared by all nodes).
struct SoftContactDynamics {
  SoftContactDynamics(const pinocchio::Model& model, std::size_t frame_id, int m);

  // K, B [N/m], [N s/m] in use (zero when the contact is inactive), kappa [1/s], unit normal n, anchor [m]
  void set_params(const Matrix3d& K, const Matrix3d& B, double kappa, const Vector3d& n,
                  const Vector3d& anchor);

  pinocchio::Model model;
  int nq, nv, m, nx;
  std::size_t frame_id;
  std::size_t joint_id;
  Matrix3d K, B;
  double kappa;
  Vector3d n;
  MatrixXd S;  // (3, m): f = S lambda
  Vector3d anchor;
  // (nv) [N m] a known external joint torque (a disturbance estimate, deburr.control.observer) acting with the controls:
  // the dynamics integrate tau + tau_ext, and the control cost regularises that total about the gravity compensation
  // (so cancelling a disturbance costs nothing); the torque limits stay on tau. Zero by default.
  VectorXd tau_ext;
  // Within one solve (the parameters fixed) a node's calc at the (x, u) of its last calc can return at once: CSQP
  // calls it again at the start of each SQP iteration on the point its line search just evaluated. Only a caller
  // that owns the solve switches this on (deburr::ControllerStep::solve), with a fresh epoch for every solve.
  bool calc_cache = false;
  std::uint64_t epoch = 0;
};

// Robot-scene collision pairs evaluated through pinocchio's GeometryModel / coal, in slots: each slot
// holds one pair (index in geom_model.collisionPairs) or is inactive. An inactive slot is a zero row
// of the constraint (g = 0, zero Jacobian); its bounds are set infinite from Python. A slot's pair can
// be changed at any time (set_slot / clear_slot) without rebuilding the action models that share the set.
struct CollisionSet {
  struct Pair {
    std::size_t pair_index;  // index in geom_model.collisionPairs
    std::size_t robot_geom;  // geometry index of the robot body
    bool robot_first;        // whether the robot body is the pair's first object
    std::size_t joint;       // parent joint of the robot body
    bool active;             // false: an empty slot (zero row)
  };
  explicit CollisionSet(const pinocchio::GeometryModel& gm);
  // a new active slot, fixed (before any assignable slot)
  void add_pair(std::size_t pair_index, std::size_t robot_geom, bool robot_first);
  void add_slots(std::size_t n);  // n new empty (assignable) slots
  void set_slot(std::size_t slot, std::size_t pair_index, std::size_t robot_geom, bool robot_first);
  // slot holds pair pair_index, its robot side found as deburr.models.geometry.robot_side does (the body attached to
  // a joint; scene solids hang from the universe); returns whether the slot changed
  bool assign_slot(std::size_t slot, std::size_t pair_index);
  void clear_slot(std::size_t slot);
  // moves scene solid gid (a geometry hanging from the universe) to placement M in the set's copy of the model
  void set_placement(std::size_t gid, const pinocchio::SE3& M);
  std::size_t size() const { return pairs.size(); }

  pinocchio::GeometryModel geom_model;
  std::vector<Pair> pairs;  // the slots: n_fixed fixed pairs, then the assignable slots
  std::size_t n_fixed = 0;
  std::vector<std::size_t> robot_geoms;  // sorted, unique: the robot bodies of the active slots

 private:
  Pair make_pair(std::size_t pair_index, std::size_t robot_geom, bool robot_first) const;
  void update_robot_geoms();
};

struct CostTerm {
  int kind;
  int nr;
  bool uses_control;
  VectorXd weight;
  Vector3d p_ref;
  Matrix3d R_ref;
  Vector3d n;
  double f_ref;
  VectorXd x_ref;
};

struct ConstraintTerm {
  int kind;
  int ng;
  bool uses_control;
  MatrixXd A;  // CON_FRICTION_CONE: (ng, m) rows, g = A lambda
};

class SoftContactActionModel;

struct SoftContactActionData : public crocoddyl::ActionDataAbstractTpl<double> {
  EIGEN_MAKE_ALIGNED_OPERATOR_NEW
  typedef crocoddyl::ActionDataAbstractTpl<double> Base;
  explicit SoftContactActionData(SoftContactActionModel* model);

  pinocchio::Data pdata;
  std::vector<pinocchio::Force> fext;
  std::unique_ptr<pinocchio::GeometryData> gdata;

  VectorXd q, v, lam, tau, a, lamdot;
  Vector3d f, p, vlin, omega, pdd;
  VectorXd tau_act;  // tau + SoftContactDynamics::tau_ext, the joint torque the dynamics integrate
  Matrix3d R;
  Matrix6x J;  // LOCAL_WORLD_ALIGNED frame Jacobian
  // derivatives
  MatrixXd da_dx, minv, dld_dx, dld_du;
  Matrix6x dv_dq, dv_dv, dacc_v_dq, dacc_dq, dacc_dv, dacc_da, Jj;
  MatrixXd dstatic;
  Matrix3x dvl_dq;
  // per-term residuals and Jacobians
  std::vector<VectorXd> r_terms;
  std::vector<bool> r_valid;
  std::vector<MatrixXd> Rx, Ru;
  std::vector<Vector3d> witness_p, witness_n;
  // the (x, u) of the last calc and the dynamics' epoch then (SoftContactDynamics::calc_cache)
  std::uint64_t cache_epoch = ~std::uint64_t(0);
  VectorXd cache_x, cache_u;
};

class SoftContactActionModel : public crocoddyl::ActionModelAbstractTpl<double> {
 public:
  EIGEN_MAKE_ALIGNED_OPERATOR_NEW
  typedef crocoddyl::ActionModelAbstractTpl<double> Base;
  typedef crocoddyl::ActionDataAbstractTpl<double> ActionDataAbstract;
  typedef crocoddyl::ActionModelBase ActionModelBase;

  SoftContactActionModel(std::shared_ptr<SoftContactDynamics> dyn, double dt, bool terminal,
                         const std::vector<int>& cost_kinds, const std::vector<int>& constraint_kinds,
                         std::shared_ptr<CollisionSet> collision);
  // constraint_dims[i] > 0 sets the row count of constraint i where its kind does not fix it (the friction cone:
  // one row per pyramid face; default 8)
  SoftContactActionModel(std::shared_ptr<SoftContactDynamics> dyn, double dt, bool terminal,
                         const std::vector<int>& cost_kinds, const std::vector<int>& constraint_kinds,
                         std::shared_ptr<CollisionSet> collision, const std::vector<int>& constraint_dims);

  void calc(const std::shared_ptr<ActionDataAbstract>& data, const Eigen::Ref<const VectorXd>& x,
            const Eigen::Ref<const VectorXd>& u) override;
  void calc(const std::shared_ptr<ActionDataAbstract>& data, const Eigen::Ref<const VectorXd>& x) override;
  void calcDiff(const std::shared_ptr<ActionDataAbstract>& data, const Eigen::Ref<const VectorXd>& x,
                const Eigen::Ref<const VectorXd>& u) override;
  void calcDiff(const std::shared_ptr<ActionDataAbstract>& data, const Eigen::Ref<const VectorXd>& x) override;
  // the state h [s] after x under the constant torque u: one semi-implicit Euler step of the dynamics alone (no
  // costs, no constraints), the integrator of calc with h in place of dt
  VectorXd integrate(const std::shared_ptr<ActionDataAbstract>& data, const Eigen::Ref<const VectorXd>& x,
                     const Eigen::Ref<const VectorXd>& u, double h);
  std::shared_ptr<ActionDataAbstract> createData() override;
  bool checkData(const std::shared_ptr<ActionDataAbstract>& data) override;
  std::shared_ptr<ActionModelBase> cloneAsDouble() const override;
  std::shared_ptr<ActionModelBase> cloneAsFloat() const override;
  void print(std::ostream& os) const override;

  // weight (nr) and reference of cost term i: position p_ref (3), orientation R_ref (9, row-major),
  // normal force (n (3), f_ref), tangential force n (3), state x_ref (nx), control and force rate: empty
  void set_cost_params(std::size_t i, const VectorXd& weight, const VectorXd& ref);
  void set_bounds(const VectorXd& lb, const VectorXd& ub);
  // bounds of one row of g (the rows of constraint i start at constraint_row(i))
  void set_bound(std::size_t row, double lb, double ub);
  std::size_t constraint_row(std::size_t i) const;
  // rows A (ng, m) of friction-cone constraint i (index among the constraints)
  void set_constraint_matrix(std::size_t i, const MatrixXd& A);

  const std::shared_ptr<SoftContactDynamics>& get_dynamics() const { return dyn_; }
  double get_dt() const { return dt_; }
  bool get_terminal() const { return terminal_; }
  const std::vector<CostTerm>& get_costs() const { return costs_; }
  // the cost terms' parameters, written in place by deburr::ControllerStep (one call per controller step)
  std::vector<CostTerm>& mutable_costs() { return costs_; }
  const std::shared_ptr<CollisionSet>& get_collision() const { return collision_; }
  const std::vector<ConstraintTerm>& get_constraints() const { return constraints_; }

 private:
  void kinematics(SoftContactActionData* d, const Eigen::Ref<const VectorXd>& x);
  void frame_quantities(SoftContactActionData* d);
  void dynamics(SoftContactActionData* d, const Eigen::Ref<const VectorXd>& x, const Eigen::Ref<const VectorXd>& u);
  void dynamics_diff(SoftContactActionData* d);
  void euler(SoftContactActionData* d, double h, Eigen::Ref<VectorXd> x_next) const;  // after dynamics()
  // the calc's point for SoftContactDynamics::calc_cache (or none, when it is off); u: none on the terminal calc
  void remember(SoftContactActionData* d, bool cache, const Eigen::Ref<const VectorXd>& x,
                const Eigen::Ref<const VectorXd>* u) const;
  void eval(SoftContactActionData* d, bool terminal);
  void eval_diff(SoftContactActionData* d, bool terminal);

  std::shared_ptr<SoftContactDynamics> dyn_;
  double dt_;
  bool terminal_;
  std::vector<CostTerm> costs_;
  std::vector<ConstraintTerm> constraints_;
  std::shared_ptr<CollisionSet> collision_;
};

}  // namespace deburr
