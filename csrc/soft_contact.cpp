// Implementation of the native soft-contact action model (see soft_contact.hpp).
#include "soft_contact.hpp"

#include <algorithm>
#include <stdexcept>

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/aba-derivatives.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/frames-derivatives.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/kinematics-derivatives.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/rnea-derivatives.hpp>
#include <pinocchio/collision/distance.hpp>
#include <pinocchio/spatial.hpp>

namespace deburr {

namespace {
using pinocchio::skew;
const pinocchio::ReferenceFrame LWA = pinocchio::LOCAL_WORLD_ALIGNED;

int cost_nr(int kind, const SoftContactDynamics& dyn) {
  switch (kind) {
    case COST_POSITION:
    case COST_ORIENTATION:
    case COST_TANGENTIAL_FORCE:
      return 3;
    case COST_NORMAL_FORCE:
      return 1;
    case COST_STATE:
      return dyn.nx;
    case COST_GRAVITY_CONTROL:
      return dyn.nv;
    case COST_FORCE_RATE:
      return dyn.m;
  }
  throw std::invalid_argument("unknown cost kind " + std::to_string(kind));
}
}  // namespace

// ---------------------------------------------------------------------------------------------------
SoftContactDynamics::SoftContactDynamics(const pinocchio::Model& model_, std::size_t frame_id_, int m_)
    : model(model_), nq(model_.nq), nv(model_.nv), m(m_), nx(model_.nq + model_.nv + m_), frame_id(frame_id_) {
  if (model.nq != model.nv) throw std::invalid_argument("soft-contact dynamics need nq == nv");
  if (m != 1 && m != 3) throw std::invalid_argument("contact dimension m must be 1 or 3");
  if (frame_id >= model.frames.size()) throw std::invalid_argument("frame id out of range");
  joint_id = model.frames[frame_id].parentJoint;
  K.setZero();
  B.setZero();
  kappa = 0.0;
  n = Vector3d(0.0, 0.0, 1.0);
  S = MatrixXd::Identity(3, m);
  anchor.setZero();
  tau_ext = VectorXd::Zero(nv);
  set_params(K, B, kappa, n, anchor);
}

void SoftContactDynamics::set_params(const Matrix3d& K_, const Matrix3d& B_, double kappa_, const Vector3d& n_,
                                     const Vector3d& anchor_) {
  K = K_;
  B = B_;
  kappa = kappa_;
  n = n_;
  anchor = anchor_;
  if (m == 1) {
    S = n;
  } else {
    S = MatrixXd::Identity(3, 3);
  }
}

// ---------------------------------------------------------------------------------------------------
CollisionSet::CollisionSet(const pinocchio::GeometryModel& gm) : geom_model(gm) {}

CollisionSet::Pair CollisionSet::make_pair(std::size_t pair_index, std::size_t robot_geom, bool robot_first) const {
  if (pair_index >= geom_model.collisionPairs.size()) throw std::invalid_argument("collision pair index out of range");
  if (robot_geom >= geom_model.geometryObjects.size()) throw std::invalid_argument("geometry index out of range");
  const pinocchio::CollisionPair& cp = geom_model.collisionPairs[pair_index];
  if ((robot_first ? cp.first : cp.second) != robot_geom)
    throw std::invalid_argument("robot geometry is not the named side of the collision pair");
  return Pair{pair_index, robot_geom, robot_first, geom_model.geometryObjects[robot_geom].parentJoint, true};
}

void CollisionSet::set_placement(std::size_t gid, const pinocchio::SE3& M) {
  if (gid >= geom_model.geometryObjects.size()) throw std::invalid_argument("set_placement: geometry index out of range");
  if (geom_model.geometryObjects[gid].parentJoint != 0)
    throw std::invalid_argument("set_placement: only scene solids (hanging from the universe) move");
  geom_model.geometryObjects[gid].placement = M;
}

void CollisionSet::update_robot_geoms() {
  robot_geoms.clear();
  for (const Pair& p : pairs)
    if (p.active) robot_geoms.push_back(p.robot_geom);
  std::sort(robot_geoms.begin(), robot_geoms.end());
  robot_geoms.erase(std::unique(robot_geoms.begin(), robot_geoms.end()), robot_geoms.end());
}

void CollisionSet::add_pair(std::size_t pair_index, std::size_t robot_geom, bool robot_first) {
  if (n_fixed != pairs.size()) throw std::invalid_argument("fixed collision pairs come before the assignable slots");
  pairs.push_back(make_pair(pair_index, robot_geom, robot_first));
  ++n_fixed;
  update_robot_geoms();
}

void CollisionSet::add_slots(std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) pairs.push_back(Pair{0, 0, true, 0, false});
}

void CollisionSet::set_slot(std::size_t slot, std::size_t pair_index, std::size_t robot_geom, bool robot_first) {
  if (slot >= pairs.size()) throw std::invalid_argument("collision slot out of range");
  pairs[slot] = make_pair(pair_index, robot_geom, robot_first);
  update_robot_geoms();
}

bool CollisionSet::assign_slot(std::size_t slot, std::size_t pair_index) {
  if (slot >= pairs.size()) throw std::invalid_argument("collision slot out of range");
  if (pair_index >= geom_model.collisionPairs.size()) throw std::invalid_argument("collision pair index out of range");
  if (pairs[slot].active && pairs[slot].pair_index == pair_index) return false;
  const pinocchio::CollisionPair& cp = geom_model.collisionPairs[pair_index];
  const bool robot_first = geom_model.geometryObjects[cp.first].parentJoint != 0;
  pairs[slot] = make_pair(pair_index, robot_first ? cp.first : cp.second, robot_first);
  update_robot_geoms();
  return true;
}

void CollisionSet::clear_slot(std::size_t slot) {
  if (slot >= pairs.size()) throw std::invalid_argument("collision slot out of range");
  pairs[slot].active = false;
  update_robot_geoms();
}

// ---------------------------------------------------------------------------------------------------
SoftContactActionData::SoftContactActionData(SoftContactActionModel* model)
    : Base(static_cast<crocoddyl::ActionModelAbstractTpl<double>*>(model)),
      pdata(model->get_dynamics()->model) {
  const SoftContactDynamics& dyn = *model->get_dynamics();
  const int nq = dyn.nq, nv = dyn.nv, m = dyn.m, nx = dyn.nx;
  fext.assign(dyn.model.njoints, pinocchio::Force::Zero());
  q = VectorXd::Zero(nq);
  v = VectorXd::Zero(nv);
  lam = VectorXd::Zero(m);
  tau = VectorXd::Zero(nv);
  tau_act = VectorXd::Zero(nv);
  a = VectorXd::Zero(nv);
  lamdot = VectorXd::Zero(m);
  f.setZero();
  p.setZero();
  vlin.setZero();
  omega.setZero();
  pdd.setZero();
  R.setIdentity();
  J = Matrix6x::Zero(6, nv);
  da_dx = MatrixXd::Zero(nv, nx);
  minv = MatrixXd::Zero(nv, nv);
  dld_dx = MatrixXd::Zero(m, nx);
  dld_du = MatrixXd::Zero(m, nv);
  dv_dq = Matrix6x::Zero(6, nv);
  dv_dv = Matrix6x::Zero(6, nv);
  dacc_v_dq = Matrix6x::Zero(6, nv);
  dacc_dq = Matrix6x::Zero(6, nv);
  dacc_dv = Matrix6x::Zero(6, nv);
  dacc_da = Matrix6x::Zero(6, nv);
  Jj = Matrix6x::Zero(6, nv);
  dstatic = MatrixXd::Zero(nv, nv);
  dvl_dq = Matrix3x::Zero(3, nv);
  if (model->get_collision()) {
    const pinocchio::GeometryModel& gm = model->get_collision()->geom_model;
    gdata.reset(new pinocchio::GeometryData(gm));
    for (std::size_t gid = 0; gid < gm.geometryObjects.size(); ++gid) {
      // scene solids are fixed in the world
      if (gm.geometryObjects[gid].parentJoint == 0) gdata->oMg[gid] = gm.geometryObjects[gid].placement;
    }
  }
  for (const CostTerm& c : model->get_costs()) {
    r_terms.push_back(VectorXd::Zero(c.nr));
    r_valid.push_back(false);
    Rx.push_back(MatrixXd::Zero(c.nr, nx));
    Ru.push_back(MatrixXd::Zero(c.nr, nv));
  }
}

// ---------------------------------------------------------------------------------------------------
SoftContactActionModel::SoftContactActionModel(std::shared_ptr<SoftContactDynamics> dyn, double dt, bool terminal,
                                               const std::vector<int>& cost_kinds,
                                               const std::vector<int>& constraint_kinds,
                                               std::shared_ptr<CollisionSet> collision)
    : SoftContactActionModel(dyn, dt, terminal, cost_kinds, constraint_kinds, collision, std::vector<int>()) {}

SoftContactActionModel::SoftContactActionModel(std::shared_ptr<SoftContactDynamics> dyn, double dt, bool terminal,
                                               const std::vector<int>& cost_kinds,
                                               const std::vector<int>& constraint_kinds,
                                               std::shared_ptr<CollisionSet> collision,
                                               const std::vector<int>& constraint_dims)
    : Base(std::make_shared<crocoddyl::StateVectorTpl<double>>(dyn->nx), dyn->nv, 0, 0, 0, 0, 0),
      dyn_(dyn),
      dt_(dt),
      terminal_(terminal),
      collision_(collision) {
  if (!(dt > 0)) throw std::invalid_argument("dt must be > 0 [s]");
  std::size_t nr = 0, ng = 0;
  for (int kind : cost_kinds) {
    CostTerm c;
    c.kind = kind;
    c.nr = cost_nr(kind, *dyn);
    c.uses_control = kind == COST_GRAVITY_CONTROL || kind == COST_FORCE_RATE;  // lambda_dot depends on tau
    if (kind == COST_TANGENTIAL_FORCE && dyn->m != 3)
      throw std::invalid_argument("the tangential force residual needs the 3D contact model");
    c.weight = VectorXd::Zero(c.nr);
    c.p_ref.setZero();
    c.R_ref.setIdentity();
    c.n = dyn->n;
    c.f_ref = 0.0;
    c.x_ref = VectorXd::Zero(dyn->nx);
    costs_.push_back(c);
    nr += c.nr;
  }
  if (!constraint_dims.empty() && constraint_dims.size() != constraint_kinds.size())
    throw std::invalid_argument("constraint_dims must be empty or have one entry per constraint");
  for (std::size_t ci = 0; ci < constraint_kinds.size(); ++ci) {
    const int kind = constraint_kinds[ci];
    const int dim = constraint_dims.empty() ? 0 : constraint_dims[ci];
    ConstraintTerm c;
    c.kind = kind;
    switch (kind) {
      case CON_TORQUE:
        c.ng = dyn->nv;
        c.uses_control = true;
        break;
      case CON_JOINT:
        c.ng = dyn->nq;
        c.uses_control = false;
        break;
      case CON_COLLISION:
        if (!collision || collision->pairs.empty())
          throw std::invalid_argument("collision constraint needs a collision set with at least one pair");
        c.ng = static_cast<int>(collision->pairs.size());
        c.uses_control = false;
        break;
      case CON_FRICTION_CONE:
        if (dyn->m != 3) throw std::invalid_argument("the friction-cone constraint needs the 3D contact model");
        c.ng = dim > 0 ? dim : 8;
        c.uses_control = false;
        c.A = MatrixXd::Zero(c.ng, dyn->m);
        break;
      default:
        throw std::invalid_argument("unknown constraint kind " + std::to_string(kind));
    }
    constraints_.push_back(c);
    ng += c.ng;
  }
  if (terminal_) {
    for (const CostTerm& c : costs_)
      if (c.uses_control) throw std::invalid_argument("a terminal model cannot hold control terms");
    for (const ConstraintTerm& c : constraints_)
      if (c.uses_control) throw std::invalid_argument("a terminal model cannot hold control constraints");
  }
  nr_ = nr;
  ng_ = ng;
  ng_T_ = terminal_ ? ng : 0;
  g_lb_ = VectorXd::Constant(ng, -std::numeric_limits<double>::infinity());
  g_ub_ = VectorXd::Constant(ng, std::numeric_limits<double>::infinity());
}

std::shared_ptr<crocoddyl::ActionDataAbstractTpl<double>> SoftContactActionModel::createData() {
  return std::allocate_shared<SoftContactActionData>(Eigen::aligned_allocator<SoftContactActionData>(), this);
}

bool SoftContactActionModel::checkData(const std::shared_ptr<ActionDataAbstract>& data) {
  return std::dynamic_pointer_cast<SoftContactActionData>(data) != nullptr;
}

std::shared_ptr<crocoddyl::ActionModelBase> SoftContactActionModel::cloneAsDouble() const {
  return std::allocate_shared<SoftContactActionModel>(Eigen::aligned_allocator<SoftContactActionModel>(), *this);
}

std::shared_ptr<crocoddyl::ActionModelBase> SoftContactActionModel::cloneAsFloat() const {
  throw std::runtime_error("deburr SoftContactActionModel: only double precision is supported");
}

void SoftContactActionModel::print(std::ostream& os) const {
  os << "deburr::SoftContactActionModel {nx=" << dyn_->nx << ", nu=" << nu_ << ", m=" << dyn_->m << ", dt=" << dt_
     << ", terminal=" << terminal_ << ", nr=" << nr_ << ", ng=" << ng_ << "}";
}

void SoftContactActionModel::set_cost_params(std::size_t i, const VectorXd& weight, const VectorXd& ref) {
  if (i >= costs_.size()) throw std::out_of_range("cost term index out of range");
  CostTerm& c = costs_[i];
  if (weight.size() != c.nr) throw std::invalid_argument("cost weight has the wrong size");
  c.weight = weight;
  switch (c.kind) {
    case COST_POSITION:
      if (ref.size() != 3) throw std::invalid_argument("position reference must have 3 entries");
      c.p_ref = ref;
      break;
    case COST_ORIENTATION:
      if (ref.size() != 9) throw std::invalid_argument("orientation reference must have 9 entries (row-major)");
      for (int r = 0; r < 3; ++r)
        for (int k = 0; k < 3; ++k) c.R_ref(r, k) = ref[3 * r + k];
      break;
    case COST_NORMAL_FORCE:
      if (ref.size() != 4) throw std::invalid_argument("normal force reference must be (n, f_ref)");
      c.n = ref.head<3>();
      c.f_ref = ref[3];
      break;
    case COST_TANGENTIAL_FORCE:
      if (ref.size() != 3) throw std::invalid_argument("tangential force reference must be n (3)");
      c.n = ref;
      break;
    case COST_STATE:
      if (ref.size() != dyn_->nx) throw std::invalid_argument("state reference must have nx entries");
      c.x_ref = ref;
      break;
    case COST_GRAVITY_CONTROL:
    case COST_FORCE_RATE:
      break;
  }
}

void SoftContactActionModel::set_bounds(const VectorXd& lb, const VectorXd& ub) {
  if (lb.size() != static_cast<long>(ng_) || ub.size() != static_cast<long>(ng_))
    throw std::invalid_argument("constraint bounds must have ng entries");
  g_lb_ = lb;
  g_ub_ = ub;
}

void SoftContactActionModel::set_bound(std::size_t row, double lb, double ub) {
  if (row >= ng_) throw std::invalid_argument("constraint row out of range");
  g_lb_[static_cast<long>(row)] = lb;
  g_ub_[static_cast<long>(row)] = ub;
}

std::size_t SoftContactActionModel::constraint_row(std::size_t i) const {
  if (i >= constraints_.size()) throw std::invalid_argument("constraint index out of range");
  std::size_t row = 0;
  for (std::size_t j = 0; j < i; ++j) row += static_cast<std::size_t>(constraints_[j].ng);
  return row;
}

void SoftContactActionModel::set_constraint_matrix(std::size_t i, const MatrixXd& A) {
  if (i >= constraints_.size()) throw std::invalid_argument("constraint index out of range");
  ConstraintTerm& c = constraints_[i];
  if (c.kind != CON_FRICTION_CONE) throw std::invalid_argument("constraint " + std::to_string(i) + " takes no matrix");
  if (A.rows() != c.ng || A.cols() != dyn_->m)
    throw std::invalid_argument("friction-cone matrix must be (ng, m)");
  c.A = A;
}

// ---------------------------------------------------------------------------------------------------
void SoftContactActionModel::frame_quantities(SoftContactActionData* d) {
  const pinocchio::Model& model = dyn_->model;
  pinocchio::Data& pd = d->pdata;
  const std::size_t fid = dyn_->frame_id;
  pinocchio::updateFramePlacement(model, pd, fid);
  d->p = pd.oMf[fid].translation();
  d->R = pd.oMf[fid].rotation();
  const pinocchio::Motion vel = pinocchio::getFrameVelocity(model, pd, fid, LWA);
  d->vlin = vel.linear();
  d->omega = vel.angular();
  d->J.setZero();
  pinocchio::getFrameJacobian(model, pd, fid, LWA, d->J);
}

void SoftContactActionModel::kinematics(SoftContactActionData* d, const Eigen::Ref<const VectorXd>& x) {
  const SoftContactDynamics& dyn = *dyn_;
  d->q = x.head(dyn.nq);
  d->v = x.segment(dyn.nq, dyn.nv);
  d->lam = x.tail(dyn.m);
  d->f = dyn.S * d->lam;
  pinocchio::forwardKinematics(dyn.model, d->pdata, d->q, d->v);
  pinocchio::computeJointJacobians(dyn.model, d->pdata);
  frame_quantities(d);
}

void SoftContactActionModel::dynamics(SoftContactActionData* d, const Eigen::Ref<const VectorXd>& x,
                                      const Eigen::Ref<const VectorXd>& u) {
  const SoftContactDynamics& dyn = *dyn_;
  const pinocchio::Model& model = dyn.model;
  pinocchio::Data& pd = d->pdata;
  d->q = x.head(dyn.nq);
  d->v = x.segment(dyn.nq, dyn.nv);
  d->lam = x.tail(dyn.m);
  d->tau = u;
  d->tau_act = u + dyn.tau_ext;
  d->f = dyn.S * d->lam;
  pinocchio::computeJointJacobians(model, pd, d->q);
  pinocchio::updateFramePlacement(model, pd, dyn.frame_id);
  const Vector3d p_tip = pd.oMf[dyn.frame_id].translation();
  const pinocchio::Force f_world(d->f, p_tip.cross(d->f));
  d->fext[dyn.joint_id] = pd.oMi[dyn.joint_id].actInv(f_world);
  d->a = pinocchio::aba(model, pd, d->q, d->v, d->tau_act, d->fext);
  pinocchio::forwardKinematics(model, pd, d->q, d->v, d->a);
  frame_quantities(d);
  const pinocchio::Motion acc = pinocchio::getFrameAcceleration(model, pd, dyn.frame_id, LWA);
  d->pdd = acc.linear() + d->omega.cross(d->vlin);
  const Vector3d ld3 = -dyn.K * d->vlin - dyn.B * d->pdd;
  d->lamdot = dyn.S.transpose() * ld3;
  if (dyn.kappa > 0.0) {
    const VectorXd lam_s = dyn.S.transpose() * (-dyn.K * (d->p - dyn.anchor) - dyn.B * d->vlin);
    d->lamdot -= dyn.kappa * (d->lam - lam_s);
  }
}

void SoftContactActionModel::dynamics_diff(SoftContactActionData* d) {
  const SoftContactDynamics& dyn = *dyn_;
  const pinocchio::Model& model = dyn.model;
  pinocchio::Data& pd = d->pdata;
  const int nq = dyn.nq, nv = dyn.nv, m = dyn.m;
  const std::size_t fid = dyn.frame_id;
  pinocchio::computeABADerivatives(model, pd, d->q, d->v, d->tau_act, d->fext);
  MatrixXd& minv = d->minv;
  minv = pd.Minv;
  minv.triangularView<Eigen::StrictlyLower>() = minv.transpose().triangularView<Eigen::StrictlyLower>();
  const auto Jl = d->J.topRows<3>();
  const auto Jw = d->J.bottomRows<3>();
  // the external force is fixed in the world, not in the joint frame: d(J^T f)/dq correction
  d->da_dx.leftCols(nq) = pd.ddq_dq + minv * (Jl.transpose() * skew(d->f) * Jw);
  d->da_dx.middleCols(nq, nv) = pd.ddq_dv;
  d->da_dx.rightCols(m) = minv * (Jl.transpose() * dyn.S);
  // contact-point velocity and classical acceleration derivatives (LOCAL derivatives rotated to world)
  pinocchio::computeForwardKinematicsDerivatives(model, pd, d->q, d->v, d->a);
  d->dv_dq.setZero();
  d->dv_dv.setZero();
  pinocchio::getFrameVelocityDerivatives(model, pd, fid, pinocchio::LOCAL, d->dv_dq, d->dv_dv);
  d->dacc_v_dq.setZero();
  d->dacc_dq.setZero();
  d->dacc_dv.setZero();
  d->dacc_da.setZero();
  pinocchio::getFrameAccelerationDerivatives(model, pd, fid, pinocchio::LOCAL, d->dacc_v_dq, d->dacc_dq, d->dacc_dv,
                                             d->dacc_da);
  const Matrix3d& R = d->R;
  const Vector3d v_l = R.transpose() * d->vlin;
  const Vector3d w_l = R.transpose() * d->omega;
  const Matrix3d wlx = skew(w_l), vlx = skew(v_l);
  d->dvl_dq = R * d->dv_dq.topRows<3>() - skew(d->vlin) * Jw;
  const Matrix3x dac_dq_l = d->dacc_dq.topRows<3>() + wlx * d->dv_dq.topRows<3>() - vlx * d->dv_dq.bottomRows<3>();
  const Matrix3x dac_dv_l = d->dacc_dv.topRows<3>() + wlx * d->dv_dv.topRows<3>() - vlx * d->dv_dv.bottomRows<3>();
  const Matrix3x A_q = R * dac_dq_l - skew(d->pdd) * Jw;
  const Matrix3x A_v = R * dac_dv_l;
  const Matrix3d& K = dyn.K;
  const Matrix3d& B = dyn.B;
  const MatrixXd St = dyn.S.transpose();
  const Matrix3x BJl = B * Jl;
  d->dld_dx.leftCols(nq) = St * (-K * d->dvl_dq - B * A_q - BJl * d->da_dx.leftCols(nq));
  d->dld_dx.middleCols(nq, nv) = St * (-K * Jl - B * A_v - BJl * d->da_dx.middleCols(nq, nv));
  d->dld_dx.rightCols(m) = St * (-BJl * d->da_dx.rightCols(m));
  if (dyn.kappa > 0.0) {
    const double k = dyn.kappa;
    d->dld_dx.leftCols(nq) += k * (St * (-K * Jl - B * d->dvl_dq));
    d->dld_dx.middleCols(nq, nv) += k * (St * (-BJl));
    d->dld_dx.rightCols(m) -= k * MatrixXd::Identity(m, m);
  }
  d->dld_du = St * (-BJl * minv);
}

// ---------------------------------------------------------------------------------------------------
void SoftContactActionModel::eval(SoftContactActionData* d, bool terminal) {
  const SoftContactDynamics& dyn = *dyn_;
  const int nq = dyn.nq, nv = dyn.nv;
  double cost = 0.0;
  for (std::size_t i = 0; i < costs_.size(); ++i) {
    const CostTerm& c = costs_[i];
    if (terminal && c.uses_control) {
      d->r_valid[i] = false;
      continue;
    }
    VectorXd& r = d->r_terms[i];
    switch (c.kind) {
      case COST_POSITION:
        r = d->p - c.p_ref;
        break;
      case COST_ORIENTATION:
        r = pinocchio::log3(Matrix3d(c.R_ref.transpose() * d->R));
        break;
      case COST_NORMAL_FORCE:
        r[0] = c.n.dot(d->f) - c.f_ref;
        break;
      case COST_TANGENTIAL_FORCE:
        r = d->f - c.n * c.n.dot(d->f);
        break;
      case COST_STATE:
        r.head(nq) = d->q - c.x_ref.head(nq);
        r.segment(nq, nv) = d->v - c.x_ref.segment(nq, nv);
        r.tail(dyn.m) = d->lam - c.x_ref.tail(dyn.m);
        break;
      case COST_GRAVITY_CONTROL: {
        const VectorXd g = pinocchio::computeGeneralizedGravity(dyn.model, d->pdata, d->q);
        r = d->tau_act - (g - d->J.topRows<3>().transpose() * d->f);
        break;
      }
      case COST_FORCE_RATE:
        r = d->lamdot;
        break;
    }
    d->r_valid[i] = true;
    cost += 0.5 * c.weight.cwiseProduct(r).dot(r);
  }
  // running cost integrated over the node (Crocoddyl's convention); terminal cost not scaled
  d->cost = terminal ? cost : dt_ * cost;
  if (constraints_.empty()) return;
  int k = 0;
  for (const ConstraintTerm& c : constraints_) {
    if (terminal && c.uses_control) continue;
    switch (c.kind) {
      case CON_TORQUE:
        d->g.segment(k, c.ng) = d->tau;
        break;
      case CON_JOINT:
        d->g.segment(k, c.ng) = d->q;
        break;
      case CON_COLLISION: {
        pinocchio::GeometryData& gd = *d->gdata;
        const pinocchio::GeometryModel& gm = collision_->geom_model;
        for (std::size_t gid : collision_->robot_geoms) {
          const pinocchio::GeometryObject& go = gm.geometryObjects[gid];
          gd.oMg[gid] = d->pdata.oMi[go.parentJoint] * go.placement;
        }
        d->witness_p.resize(collision_->pairs.size());
        d->witness_n.resize(collision_->pairs.size());
        for (std::size_t j = 0; j < collision_->pairs.size(); ++j) {
          const CollisionSet::Pair& pr = collision_->pairs[j];
          if (!pr.active) {  // empty slot: a zero row
            d->g[k + static_cast<int>(j)] = 0.0;
            d->witness_p[j].setZero();
            d->witness_n[j].setZero();
            continue;
          }
          const coal::DistanceResult& res = pinocchio::computeDistance(gm, gd, pr.pair_index);
          d->g[k + static_cast<int>(j)] = res.min_distance;
          const Vector3d n12 = res.normal;  // from the pair's first object to its second
          if (pr.robot_first) {
            d->witness_p[j] = res.nearest_points[0];
            d->witness_n[j] = n12;
          } else {
            d->witness_p[j] = res.nearest_points[1];
            d->witness_n[j] = -n12;
          }
        }
        break;
      }
      case CON_FRICTION_CONE:
        d->g.segment(k, c.ng).noalias() = c.A * d->lam;
        break;
    }
    k += c.ng;
  }
  if (k < d->g.size()) d->g.tail(d->g.size() - k).setZero();
}

void SoftContactActionModel::eval_diff(SoftContactActionData* d, bool terminal) {
  const SoftContactDynamics& dyn = *dyn_;
  const int nq = dyn.nq, nv = dyn.nv, m = dyn.m, nx = dyn.nx;
  d->Lx.setZero();
  d->Lxx.setZero();
  if (!terminal) {
    d->Lu.setZero();
    d->Luu.setZero();
    d->Lxu.setZero();
  }
  const auto Jl = d->J.topRows<3>();
  const auto Jw = d->J.bottomRows<3>();
  for (std::size_t i = 0; i < costs_.size(); ++i) {
    if (!d->r_valid[i]) continue;
    const CostTerm& c = costs_[i];
    if (c.weight.isZero(0.0)) continue;
    const VectorXd& r = d->r_terms[i];
    const VectorXd wr = c.weight.cwiseProduct(r);
    MatrixXd& Rx = d->Rx[i];
    switch (c.kind) {
      case COST_POSITION:
        // Rx = [Jl, 0]: only q columns
        d->Lx.head(nq).noalias() += Jl.transpose() * wr;
        d->Lxx.topLeftCorner(nq, nq).noalias() += Jl.transpose() * c.weight.asDiagonal() * Jl;
        break;
      case COST_ORIENTATION: {
        Matrix3d Jlog;
        pinocchio::Jlog3(Matrix3d(c.R_ref.transpose() * d->R), Jlog);
        const Matrix3x Rq = Jlog * (d->R.transpose() * Jw);
        d->Lx.head(nq).noalias() += Rq.transpose() * wr;
        d->Lxx.topLeftCorner(nq, nq).noalias() += Rq.transpose() * c.weight.asDiagonal() * Rq;
        break;
      }
      case COST_NORMAL_FORCE: {
        const VectorXd nS = dyn.S.transpose() * c.n;  // (m,)
        d->Lx.tail(m) += nS * wr[0];
        d->Lxx.bottomRightCorner(m, m) += c.weight[0] * nS * nS.transpose();
        break;
      }
      case COST_TANGENTIAL_FORCE: {
        const Matrix3d P = Matrix3d::Identity() - c.n * c.n.transpose();
        d->Lx.tail(m) += P.transpose() * wr;
        d->Lxx.bottomRightCorner(m, m) += P.transpose() * c.weight.asDiagonal() * P;
        break;
      }
      case COST_STATE:
        d->Lx += wr;
        d->Lxx.diagonal() += c.weight;
        break;
      case COST_GRAVITY_CONTROL: {
        // static torque g - J_j^T phi with phi fixed in the joint frame, plus the world-fixed force term
        d->dstatic.setZero();
        pinocchio::computeStaticTorqueDerivatives(dyn.model, d->pdata, d->q, d->fext, d->dstatic);
        Rx.setZero();
        Rx.leftCols(nq) = -(d->dstatic - Jl.transpose() * skew(d->f) * Jw);
        Rx.rightCols(m) = Jl.transpose() * dyn.S;
        // Ru = I
        const MatrixXd WRx = c.weight.asDiagonal() * Rx;
        d->Lx.noalias() += Rx.transpose() * wr;
        d->Lxx.noalias() += Rx.transpose() * WRx;
        d->Lu += wr;
        d->Luu.diagonal() += c.weight;
        d->Lxu.noalias() += WRx.transpose();
        break;
      }
      case COST_FORCE_RATE: {
        // Rx = dld_dx, Ru = dld_du (filled by dynamics_diff)
        const MatrixXd WRx = c.weight.asDiagonal() * d->dld_dx;
        const MatrixXd WRu = c.weight.asDiagonal() * d->dld_du;
        d->Lx.noalias() += d->dld_dx.transpose() * wr;
        d->Lxx.noalias() += d->dld_dx.transpose() * WRx;
        d->Lu.noalias() += d->dld_du.transpose() * wr;
        d->Luu.noalias() += d->dld_du.transpose() * WRu;
        d->Lxu.noalias() += d->dld_dx.transpose() * WRu;
        break;
      }
    }
  }
  if (!terminal) {  // as in eval: the running cost is integrated over the node
    d->Lx *= dt_;
    d->Lxx *= dt_;
    d->Lu *= dt_;
    d->Luu *= dt_;
    d->Lxu *= dt_;
  }
  if (constraints_.empty()) return;
  d->Gx.setZero();
  d->Gu.setZero();
  int k = 0;
  for (const ConstraintTerm& c : constraints_) {
    if (terminal && c.uses_control) continue;
    switch (c.kind) {
      case CON_TORQUE:
        d->Gu.block(k, 0, c.ng, nv).setIdentity();
        break;
      case CON_JOINT:
        d->Gx.block(k, 0, c.ng, nq).setIdentity();
        break;
      case CON_COLLISION:
        for (std::size_t j = 0; j < collision_->pairs.size(); ++j) {
          const CollisionSet::Pair& pr = collision_->pairs[j];
          if (!pr.active) continue;  // empty slot: its row stays zero
          d->Jj.setZero();
          pinocchio::getJointJacobian(dyn.model, d->pdata, pr.joint, pinocchio::WORLD, d->Jj);
          const Matrix3x Jp = d->Jj.topRows<3>() - skew(d->witness_p[j]) * d->Jj.bottomRows<3>();
          d->Gx.block(k + static_cast<int>(j), 0, 1, nq) = -(d->witness_n[j].transpose() * Jp);
        }
        break;
      case CON_FRICTION_CONE:
        d->Gx.block(k, nq + nv, c.ng, m) = c.A;
        break;
    }
    k += c.ng;
  }
  (void)nx;
}

// ---------------------------------------------------------------------------------------------------
void SoftContactActionModel::calc(const std::shared_ptr<ActionDataAbstract>& data, const Eigen::Ref<const VectorXd>& x,
                                  const Eigen::Ref<const VectorXd>& u) {
  if (terminal_) {
    calc(data, x);
    return;
  }
  if (x.size() != dyn_->nx || u.size() != dyn_->nv) throw std::invalid_argument("x or u has the wrong size");
  SoftContactActionData* d = static_cast<SoftContactActionData*>(data.get());
  const bool cache = dyn_->calc_cache;
  if (cache && d->cache_epoch == dyn_->epoch && d->cache_x == x && d->cache_u == u) return;
  dynamics(d, x, u);
  euler(d, dt_, d->xnext);
  eval(d, false);
  remember(d, cache, x, &u);
}

void SoftContactActionModel::remember(SoftContactActionData* d, bool cache, const Eigen::Ref<const VectorXd>& x,
                                      const Eigen::Ref<const VectorXd>* u) const {
  if (!cache) {
    d->cache_epoch = ~std::uint64_t(0);
    return;
  }
  d->cache_epoch = dyn_->epoch;
  d->cache_x = x;
  if (u != nullptr) d->cache_u = *u;
}

void SoftContactActionModel::euler(SoftContactActionData* d, double h, Eigen::Ref<VectorXd> x_next) const {
  const int nq = dyn_->nq, nv = dyn_->nv, m = dyn_->m;
  const VectorXd v_next = d->v + h * d->a;
  x_next.head(nq) = d->q + h * v_next;
  x_next.segment(nq, nv) = v_next;
  x_next.tail(m) = d->lam + h * d->lamdot;
}

VectorXd SoftContactActionModel::integrate(const std::shared_ptr<ActionDataAbstract>& data,
                                           const Eigen::Ref<const VectorXd>& x, const Eigen::Ref<const VectorXd>& u,
                                           double h) {
  if (x.size() != dyn_->nx || u.size() != dyn_->nv) throw std::invalid_argument("x or u has the wrong size");
  if (!(h >= 0.0) || !std::isfinite(h)) throw std::invalid_argument("the integration step must be a number >= 0");
  SoftContactActionData* d = static_cast<SoftContactActionData*>(data.get());
  dynamics(d, x, u);
  VectorXd x_next(dyn_->nx);
  euler(d, h, x_next);
  return x_next;
}

void SoftContactActionModel::calc(const std::shared_ptr<ActionDataAbstract>& data,
                                  const Eigen::Ref<const VectorXd>& x) {
  if (x.size() != dyn_->nx) throw std::invalid_argument("x has the wrong size");
  SoftContactActionData* d = static_cast<SoftContactActionData*>(data.get());
  const bool cache = dyn_->calc_cache;
  if (cache && d->cache_epoch == dyn_->epoch && d->cache_x == x) return;
  kinematics(d, x);
  d->xnext = x;
  eval(d, true);
  remember(d, cache, x, nullptr);
}

void SoftContactActionModel::calcDiff(const std::shared_ptr<ActionDataAbstract>& data,
                                      const Eigen::Ref<const VectorXd>& x, const Eigen::Ref<const VectorXd>& u) {
  if (terminal_) {
    calcDiff(data, x);
    return;
  }
  (void)x;
  (void)u;
  SoftContactActionData* d = static_cast<SoftContactActionData*>(data.get());
  dynamics_diff(d);
  const int nq = dyn_->nq, nv = dyn_->nv, m = dyn_->m, nx = dyn_->nx;
  const double dt = dt_;
  MatrixXd& Fx = d->Fx;
  MatrixXd& Fu = d->Fu;
  Fx.setZero();
  Fu.setZero();
  // v+ rows
  Fx.middleRows(nq, nv) = dt * d->da_dx;
  Fx.block(nq, nq, nv, nv).diagonal().array() += 1.0;
  Fu.middleRows(nq, nv) = dt * d->minv;
  // q+ rows: q + dt v+
  Fx.topRows(nq) = dt * Fx.middleRows(nq, nv);
  Fx.topLeftCorner(nq, nq).diagonal().array() += 1.0;
  Fu.topRows(nq) = dt * Fu.middleRows(nq, nv);
  // lambda+ rows
  Fx.bottomRows(m) = dt * d->dld_dx;
  Fx.bottomRightCorner(m, m).diagonal().array() += 1.0;
  Fu.bottomRows(m) = dt * d->dld_du;
  (void)nx;
  eval_diff(d, false);
}

void SoftContactActionModel::calcDiff(const std::shared_ptr<ActionDataAbstract>& data,
                                      const Eigen::Ref<const VectorXd>& x) {
  (void)x;
  SoftContactActionData* d = static_cast<SoftContactActionData*>(data.get());
  eval_diff(d, true);
}

}  // namespace deburr
