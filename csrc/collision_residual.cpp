// Signed distances of robot-scene pairs as a Crocoddyl residual (d_ij(q), one row per pair), for the rigid timing
// baseline of `deburr bench mpc` (Crocoddyl's own ResidualModelPairCollision is not in the installed wheel).
// The same formulas as the soft-contact model's CON_COLLISION constraint (soft_contact.cpp): coal distance and
// nearest points, d(d)/dq = -n^T (J_lin - [p]x J_ang) of the robot body's joint.
#include <boost/python.hpp>
#include <eigenpy/eigenpy.hpp>

#include <crocoddyl/core/residual-base.hpp>

#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/collision/distance.hpp>
#include <pinocchio/spatial.hpp>

#include "soft_contact.hpp"

namespace deburr {

class SignedDistanceResidual;

struct SignedDistanceData : public crocoddyl::ResidualDataAbstractTpl<double> {
  EIGEN_MAKE_ALIGNED_OPERATOR_NEW
  typedef crocoddyl::ResidualDataAbstractTpl<double> Base;
  SignedDistanceData(SignedDistanceResidual* model, crocoddyl::DataCollectorAbstractTpl<double>* shared);
  pinocchio::Data pd;
  pinocchio::GeometryData gd;
  std::vector<Vector3d> witness_p, witness_n;
  Matrix6x Jj;
};

class SignedDistanceResidual : public crocoddyl::ResidualModelAbstractTpl<double> {
 public:
  EIGEN_MAKE_ALIGNED_OPERATOR_NEW
  typedef crocoddyl::ResidualModelAbstractTpl<double> Base;
  typedef crocoddyl::ResidualDataAbstractTpl<double> ResidualDataAbstract;

  SignedDistanceResidual(std::shared_ptr<crocoddyl::StateAbstractTpl<double>> state, std::size_t nu,
                         const pinocchio::Model& model, std::shared_ptr<CollisionSet> collision)
      : Base(state, collision->pairs.size(), nu, true, false, false), collision_(collision), model_(model) {
    if (static_cast<int>(state->get_nq()) != model.nq) throw std::invalid_argument("state and model do not match");
    if (collision->pairs.empty()) throw std::invalid_argument("the signed-distance residual needs at least one pair");
  }

  void calc(const std::shared_ptr<ResidualDataAbstract>& data, const Eigen::Ref<const VectorXd>& x,
            const Eigen::Ref<const VectorXd>&) override {
    SignedDistanceData* d = static_cast<SignedDistanceData*>(data.get());
    const VectorXd q = x.head(model_.nq);
    pinocchio::forwardKinematics(model_, d->pd, q);
    const pinocchio::GeometryModel& gm = collision_->geom_model;
    for (std::size_t gid : collision_->robot_geoms) {
      const pinocchio::GeometryObject& go = gm.geometryObjects[gid];
      d->gd.oMg[gid] = d->pd.oMi[go.parentJoint] * go.placement;
    }
    for (std::size_t j = 0; j < collision_->pairs.size(); ++j) {
      const CollisionSet::Pair& pr = collision_->pairs[j];
      // the scene side where the set holds it now (CollisionSet::set_placement moves a scene solid)
      const pinocchio::CollisionPair& cp = gm.collisionPairs[pr.pair_index];
      const std::size_t sg = pr.robot_first ? cp.second : cp.first;
      d->gd.oMg[sg] = gm.geometryObjects[sg].placement;
      const coal::DistanceResult& res = pinocchio::computeDistance(gm, d->gd, pr.pair_index);
      d->r[static_cast<long>(j)] = res.min_distance;
      const Vector3d n12 = res.normal;
      d->witness_p[j] = pr.robot_first ? res.nearest_points[0] : res.nearest_points[1];
      d->witness_n[j] = pr.robot_first ? n12 : Vector3d(-n12);
    }
  }
  void calc(const std::shared_ptr<ResidualDataAbstract>& data, const Eigen::Ref<const VectorXd>& x) override {
    calc(data, x, VectorXd::Zero(nu_));
  }

  void calcDiff(const std::shared_ptr<ResidualDataAbstract>& data, const Eigen::Ref<const VectorXd>& x,
                const Eigen::Ref<const VectorXd>&) override {
    SignedDistanceData* d = static_cast<SignedDistanceData*>(data.get());
    pinocchio::computeJointJacobians(model_, d->pd, x.head(model_.nq));
    d->Rx.setZero();
    for (std::size_t j = 0; j < collision_->pairs.size(); ++j) {
      const CollisionSet::Pair& pr = collision_->pairs[j];
      d->Jj.setZero();
      pinocchio::getJointJacobian(model_, d->pd, pr.joint, pinocchio::WORLD, d->Jj);
      const Matrix3x Jp = d->Jj.topRows<3>() - pinocchio::skew(d->witness_p[j]) * d->Jj.bottomRows<3>();
      d->Rx.block(static_cast<long>(j), 0, 1, model_.nv) = -(d->witness_n[j].transpose() * Jp);
    }
  }
  void calcDiff(const std::shared_ptr<ResidualDataAbstract>& data, const Eigen::Ref<const VectorXd>& x) override {
    calcDiff(data, x, VectorXd::Zero(nu_));
  }

  std::shared_ptr<ResidualDataAbstract> createData(crocoddyl::DataCollectorAbstractTpl<double>* const data) override {
    return std::allocate_shared<SignedDistanceData>(Eigen::aligned_allocator<SignedDistanceData>(), this, data);
  }
  std::shared_ptr<crocoddyl::ResidualModelBase> cloneAsDouble() const override {
    return std::allocate_shared<SignedDistanceResidual>(Eigen::aligned_allocator<SignedDistanceResidual>(), *this);
  }
  std::shared_ptr<crocoddyl::ResidualModelBase> cloneAsFloat() const override {
    throw std::runtime_error("deburr SignedDistanceResidual: only double precision is supported");
  }

  const std::shared_ptr<CollisionSet>& collision() const { return collision_; }
  const pinocchio::Model& model() const { return model_; }

 private:
  std::shared_ptr<CollisionSet> collision_;
  pinocchio::Model model_;
};

SignedDistanceData::SignedDistanceData(SignedDistanceResidual* model,
                                       crocoddyl::DataCollectorAbstractTpl<double>* shared)
    : Base(model, shared), pd(model->model()), gd(model->collision()->geom_model) {
  const pinocchio::GeometryModel& gm = model->collision()->geom_model;
  for (std::size_t gid = 0; gid < gm.geometryObjects.size(); ++gid)
    if (gm.geometryObjects[gid].parentJoint == 0) gd.oMg[gid] = gm.geometryObjects[gid].placement;
  witness_p.assign(model->collision()->pairs.size(), Vector3d::Zero());
  witness_n.assign(model->collision()->pairs.size(), Vector3d::Zero());
  Jj = Matrix6x::Zero(6, model->model().nv);
}

namespace bp = boost::python;

namespace {
std::shared_ptr<SignedDistanceResidual> make_residual(std::shared_ptr<crocoddyl::StateAbstractTpl<double>> state,
                                                      std::size_t nu, const pinocchio::Model& model,
                                                      std::shared_ptr<CollisionSet> collision) {
  return std::allocate_shared<SignedDistanceResidual>(Eigen::aligned_allocator<SignedDistanceResidual>(), state, nu,
                                                      model, collision);
}
}  // namespace

void expose_collision_residual() {
  bp::class_<SignedDistanceResidual, std::shared_ptr<SignedDistanceResidual>,
             bp::bases<crocoddyl::ResidualModelAbstractTpl<double>>, boost::noncopyable>(
      "SignedDistanceResidual",
      "Signed distances [m] of a CollisionSet's robot-scene pairs, a Crocoddyl residual (for ConstraintModelResidual).",
      bp::no_init)
      .def("__init__", bp::make_constructor(&make_residual, bp::default_call_policies(),
                                            bp::args("state", "nu", "model", "collision")));
}

}  // namespace deburr
