// Implementation of deburr::FastCSQP (see fast_csqp.hpp). Each kernel below mirrors the CSQP member function
// named in its comment, node by node and term by term (the zero terms of the constraint rows left out).
#include "fast_csqp.hpp"

#include <algorithm>
#include <cmath>
#include <iterator>
#include <limits>

#include <Eigen/Cholesky>
#include <boost/python.hpp>
#include <crocoddyl/core/utils/stop-watch.hpp>

namespace deburr {

namespace {
constexpr int NU = 7;
constexpr int NQ = 7;  // the leading state columns (joint positions) a constraint Jacobian may be confined to

// CSQP keeps the start time of a solve and its timeout flag private; computeDirection needs both, as CSQP's own
// does. A member pointer named in an explicit instantiation is the standard way to reach them.
template <typename Tag, typename Tag::type M>
struct Reach {
  friend typename Tag::type member(Tag) { return M; }
};
struct StartTime {
  typedef double mim_solvers::SolverCSQP::*type;
  friend type member(StartTime);
};
struct TimeReached {
  typedef bool mim_solvers::SolverCSQP::*type;
  friend type member(TimeReached);
};
template struct Reach<StartTime, &mim_solvers::SolverCSQP::start_time_>;
template struct Reach<TimeReached, &mim_solvers::SolverCSQP::max_solve_time_reached_>;

template <int R, int C>
using CMap = Eigen::Map<const Eigen::Matrix<double, R, C>>;
template <int R, int C>
using CMapRow = Eigen::Map<const Eigen::Matrix<double, R, C, Eigen::RowMajor>>;
template <int N>
using VMap = Eigen::Map<Eigen::Matrix<double, N, 1>>;
template <int N>
using CVMap = Eigen::Map<const Eigen::Matrix<double, N, 1>>;

// out += Gx^T dual over the non-zero rows of Gx, whose transpose GT holds the leading `lead` columns (NQ or NX)
template <int NX, typename Out>
inline void add_GxT(const Eigen::MatrixXd& GT, int lead, const std::vector<int>& rows, const Eigen::VectorXd& dual,
                    Out&& out) {
  if (lead == NQ)
    for (int i : rows) out.template head<NQ>().noalias() += CVMap<NQ>(GT.col(i).data()) * dual[i];
  else
    for (int i : rows) out.noalias() += CVMap<NX>(GT.col(i).data()) * dual[i];
}
}  // namespace

FastCSQP::FastCSQP(std::shared_ptr<crocoddyl::ShootingProblem> problem) : mim_solvers::SolverCSQP(problem) {}

bool FastCSQP::supports(std::size_t ndx, std::size_t nu) {
  return nu == static_cast<std::size_t>(NU) && (ndx == 14 || ndx == 15 || ndx == 17);
}

void FastCSQP::computeDirection(const bool recalcDiff) {
  const std::size_t ndx = problem_->get_ndx();
  bool fixed = !with_qp_callbacks_ && supports(ndx, NU);
  for (const auto& m : problem_->get_runningModels()) fixed = fixed && m->get_nu() == static_cast<std::size_t>(NU);
  used_fixed_ = fixed;
  if (!fixed) {
    mim_solvers::SolverCSQP::computeDirection(recalcDiff);
    return;
  }
  if (ndx == 14)
    direction<14>();
  else if (ndx == 15)
    direction<15>();
  else
    direction<17>();
}

// SolverCSQP::computeDirection, with the fixed-size passes
template <int NX>
void FastCSQP::direction() {
  reset_params();
  detect<NX>();  // the constraint Jacobians stay as they are through the QP
  if (equality_qp_initial_guess_) {
    factorise<NX>(false);
    rollout<NX>(dx_, du_);
  }
  const double start = this->*member(StartTime());
  const std::size_t floor = iter_ == 0 ? min_qp_iters_ : 0;  // the first SQP iteration's guaranteed QP iterations
  for (qp_iters_ = 1; qp_iters_ < max_qp_iters_ + 1; ++qp_iters_) {
    if (qp_iters_ > floor && crocoddyl::getProfiler().take_time() - start >= get_max_solve_time()) {
      qp_iters_--;
      this->*member(TimeReached()) = true;
      break;
    }
    if (qp_iters_ % rho_update_interval_ == 1 || rho_update_interval_ == 1) {
      factorise<NX>(true);  // with the current rho
    } else {
      backward<NX>();
    }
    rollout<NX>(dxtilde_, dutilde_);
    update_lagrangian<NX>(static_cast<int>(qp_iters_));
    update_rho_vec(static_cast<int>(qp_iters_));
    if (qp_iters_ % rho_update_interval_ == 0) {
      if (std::fabs(eps_rel_) <= std::numeric_limits<double>::epsilon()) {
        norm_primal_tolerance_ = eps_abs_;
        norm_dual_tolerance_ = eps_abs_;
      } else {
        norm_primal_tolerance_ = eps_abs_ + eps_rel_ * norm_primal_rel_;
        norm_dual_tolerance_ = eps_abs_ + eps_rel_ * norm_dual_rel_;
      }
      if (norm_primal_ <= norm_primal_tolerance_ && norm_dual_ <= norm_dual_tolerance_) break;
    }
  }
}

template <int NX>
void FastCSQP::detect() {
  const std::size_t T = problem_->get_T();
  const auto& datas = problem_->get_runningDatas();
  const auto& models = problem_->get_runningModels();
  vxx_fs_.resize(T);
  GxT_.resize(T + 1);
  GuT_.resize(T + 1);
  rows_x_.resize(T + 1);
  rows_u_.resize(T + 1);
  Qinv_.resize(T);
  lead_.resize(T + 1);
  cdx_.resize(T + 1);
  dual_.resize(T + 1);
  for (std::size_t t = 0; t <= T; ++t) {
    const bool term = t == T;
    const auto& d = term ? problem_->get_terminalData() : datas[t];
    const std::size_t ng = term ? problem_->get_terminalModel()->get_ng() : models[t]->get_ng();
    rows_x_[t].clear();
    rows_u_[t].clear();
    int lead = 0;
    for (std::size_t i = 0; i < ng; ++i)
      for (int j = NX - 1; j >= lead; --j)
        if (d->Gx(i, j) != 0.0) {
          lead = j + 1;
          break;
        }
    lead_[t] = lead <= NQ ? NQ : NX;  // the joint and collision rows of this controller touch q alone
    GxT_[t].resize(lead_[t], ng);
    GxT_[t] = d->Gx.leftCols(lead_[t]).transpose();
    for (std::size_t i = 0; i < ng; ++i)
      if (!GxT_[t].col(i).isZero(0.0)) rows_x_[t].push_back(static_cast<int>(i));
    if (!term) {
      GuT_[t] = d->Gu.transpose();
      for (std::size_t i = 0; i < ng; ++i)
        if (!GuT_[t].col(i).isZero(0.0)) rows_u_[t].push_back(static_cast<int>(i));
    }
    cdx_[t].resize(ng);
    dual_[t].resize(ng);
  }
}

// out += sum over the rows i of G^T: rho_i a_i b_i^T, with a_i, b_i the columns i of AT, BT (fixed sizes RA, RB)
template <int RA, int RB, typename Out>
inline void add_rank1(const Eigen::MatrixXd& AT, const Eigen::MatrixXd& BT, const std::vector<int>& rows,
                      const Eigen::VectorXd& rho, Out&& out) {
  for (int i : rows) out.noalias() += (rho[i] * CVMap<RA>(AT.col(i).data())) * CVMap<RB>(BT.col(i).data()).transpose();
}

// SolverCSQP::backwardPass (constrained) and SolverCSQP::backwardPass_without_constraints
template <int NX>
void FastCSQP::factorise(const bool constrained) {
  typedef Eigen::Matrix<double, NX, 1> VecX;
  typedef Eigen::Matrix<double, NU, 1> VecU;
  typedef Eigen::Matrix<double, NX, NX> MatXX;
  typedef Eigen::Matrix<double, NU, NX> MatUX;
  typedef Eigen::Matrix<double, NX, NU> MatXU;
  typedef Eigen::Matrix<double, NU, NU> MatUU;
  typedef Eigen::Map<MatXX> MXX;
  const std::size_t T = problem_->get_T();
  const auto& datas = problem_->get_runningDatas();
  const auto& d_T = problem_->get_terminalData();
  const std::size_t ngT = problem_->get_terminalModel()->get_ng();
  {
    MXX Vxx(Vxx_.back().data());
    VMap<NX> Vx(Vx_.back().data());
    Vxx = CMap<NX, NX>(d_T->Lxx.data());
    Vx = CVMap<NX>(d_T->Lx.data());
    if (constrained) {
      Vxx.diagonal().array() += sigma_;
      Vx.noalias() -= sigma_ * CVMap<NX>(dx_.back().data());
      if (ngT) {
        Eigen::VectorXd& dual = dual_.back();
        dual = y_.back() - rho_vec_.back().cwiseProduct(z_.back());
        const int lead = lead_.back();
        if (lead == NQ)
          add_rank1<NQ, NQ>(GxT_.back(), GxT_.back(), rows_x_.back(), rho_vec_.back(),
                            Vxx.template topLeftCorner<NQ, NQ>());
        else
          add_rank1<NX, NX>(GxT_.back(), GxT_.back(), rows_x_.back(), rho_vec_.back(), Vxx);
        add_GxT<NX>(GxT_.back(), lead, rows_x_.back(), dual, Vx);
      }
    }
    if (!std::isnan(preg_)) Vxx.diagonal().array() += preg_;
  }
  for (int t = static_cast<int>(T) - 1; t >= 0; --t) {
    const auto& d = datas[t];
    const std::size_t ng = d->Gx.rows();
    const CMap<NX, NX> Fx(d->Fx.data());
    const CMap<NX, NU> Fu(d->Fu.data());
    const CMap<NX, NX> Vxx_p(Vxx_[t + 1].data());
    VecX vxx_fs = Vxx_p.lazyProduct(CVMap<NX>(fs_[t + 1].data()));
    if (constrained) {
      vxx_fs_[t].resize(NX);
      VMap<NX>(vxx_fs_[t].data()) = vxx_fs;
    }
    const VecX vx = vxx_fs + CVMap<NX>(Vx_[t + 1].data());
    const MatXX FxTVxx = Fx.transpose().lazyProduct(Vxx_p);
    const MatUX FuTVxx = Fu.transpose().lazyProduct(Vxx_p);
    VecX qx = CVMap<NX>(d->Lx.data());
    MatXX qxx = CMap<NX, NX>(d->Lxx.data());
    VecU qu = CVMap<NU>(d->Lu.data());
    MatUU quu = CMap<NU, NU>(d->Luu.data());
    MatXU qxu = CMap<NX, NU>(d->Lxu.data());
    if (constrained) {
      qx.noalias() -= sigma_ * CVMap<NX>(dx_[t].data());
      qxx.diagonal().array() += sigma_;
      qu.noalias() -= sigma_ * CVMap<NU>(du_[t].data());
      quu.diagonal().array() += sigma_;
      if (ng != 0) {
        Eigen::VectorXd& dual = dual_[t];
        dual = y_[t] - rho_vec_[t].cwiseProduct(z_[t]);
        const Eigen::VectorXd& rho = rho_vec_[t];
        if (t > 0) {
          add_GxT<NX>(GxT_[t], lead_[t], rows_x_[t], dual, qx);
          if (lead_[t] == NQ)
            add_rank1<NQ, NQ>(GxT_[t], GxT_[t], rows_x_[t], rho, qxx.template topLeftCorner<NQ, NQ>());
          else
            add_rank1<NX, NX>(GxT_[t], GxT_[t], rows_x_[t], rho, qxx);
          // Gx^T rho Gu: the rows with both a state and a control part
          both_.clear();
          std::set_intersection(rows_x_[t].begin(), rows_x_[t].end(), rows_u_[t].begin(), rows_u_[t].end(),
                                std::back_inserter(both_));
          if (lead_[t] == NQ)
            add_rank1<NQ, NU>(GxT_[t], GuT_[t], both_, rho, qxu.template topRows<NQ>());
          else
            add_rank1<NX, NU>(GxT_[t], GuT_[t], both_, rho, qxu);
        }
        for (int i : rows_u_[t]) qu.noalias() += CVMap<NU>(GuT_[t].col(i).data()) * dual[i];
        add_rank1<NU, NU>(GuT_[t], GuT_[t], rows_u_[t], rho, quu);
      }
    }
    qx.noalias() += Fx.transpose().lazyProduct(vx);
    qxx.noalias() += FxTVxx.lazyProduct(Fx);
    qu.noalias() += Fu.transpose().lazyProduct(vx);
    quu.noalias() += FuTVxx.lazyProduct(Fu);
    if (!std::isnan(dreg_)) quu.diagonal().array() += dreg_;
    qxu.noalias() += FxTVxx.lazyProduct(Fu);
    VMap<NX>(Qx_[t].data()) = qx;
    MXX(Qxx_[t].data()) = qxx;
    VMap<NU>(Qu_[t].data()) = qu;
    Eigen::Map<MatUU>(Quu_[t].data()) = quu;
    Eigen::Map<MatXU>(Qxu_[t].data()) = qxu;
    Eigen::Map<Eigen::Matrix<double, NU, NX, Eigen::RowMajor>>(FuTVxx_p_[t].data()) = FuTVxx;  // row-major there
    computeGains(t);  // CSQP's: Quu's Cholesky factorisation (throws if it fails), K and k
    const CMapRow<NU, NX> K(K_[t].data());
    VecX vxt = qx;
    vxt.noalias() -= K.transpose().lazyProduct(qu);
    MatXX vxxt = qxx;
    vxxt.noalias() -= qxu.lazyProduct(K);
    VMap<NX>(Vx_[t].data()) = vxt;
    MXX Vxx(Vxx_[t].data());
    Vxx = 0.5 * (vxxt + vxxt.transpose());
    if (!std::isnan(preg_)) Vxx.diagonal().array() += preg_;
    if (constrained) Qinv_[t] = Quu_llt_[t].solve(Eigen::MatrixXd::Identity(NU, NU));
  }
}

// SolverCSQP::backwardPass_without_rho_update
template <int NX>
void FastCSQP::backward() {
  typedef Eigen::Matrix<double, NX, 1> VecX;
  typedef Eigen::Matrix<double, NU, 1> VecU;
  const std::size_t T = problem_->get_T();
  const auto& datas = problem_->get_runningDatas();
  const auto& d_T = problem_->get_terminalData();
  const std::size_t ngT = problem_->get_terminalModel()->get_ng();
  {
    VMap<NX> Vx(Vx_.back().data());
    Vx = CVMap<NX>(d_T->Lx.data());
    Vx.noalias() -= sigma_ * CVMap<NX>(dx_.back().data());
    if (ngT) {
      Eigen::VectorXd& dual = dual_.back();
      dual = y_.back();
      dual.noalias() -= rho_vec_.back().cwiseProduct(z_.back());
      add_GxT<NX>(GxT_.back(), lead_.back(), rows_x_.back(), dual, Vx);
    }
  }
  for (int t = static_cast<int>(T) - 1; t >= 0; --t) {
    const auto& d = datas[t];
    const std::size_t ng = d->Gx.rows();
    const VecX vx = CVMap<NX>(vxx_fs_[t].data()) + CVMap<NX>(Vx_[t + 1].data());
    VecX qx = CVMap<NX>(d->Lx.data());
    qx.noalias() -= sigma_ * CVMap<NX>(dx_[t].data());
    VecU qu = CVMap<NU>(d->Lu.data());
    qu.noalias() -= sigma_ * CVMap<NU>(du_[t].data());
    if (ng != 0) {
      Eigen::VectorXd& dual = dual_[t];
      dual = y_[t];
      dual.noalias() -= rho_vec_[t].cwiseProduct(z_[t]);
      if (t > 0) add_GxT<NX>(GxT_[t], lead_[t], rows_x_[t], dual, qx);
      const Eigen::MatrixXd& GT = GuT_[t];
      for (int i : rows_u_[t]) qu.noalias() += CVMap<NU>(GT.col(i).data()) * dual[i];
    }
    qx.noalias() += CMap<NX, NX>(d->Fx.data()).transpose().lazyProduct(vx);
    qu.noalias() += CMap<NX, NU>(d->Fu.data()).transpose().lazyProduct(vx);
    VMap<NX>(Qx_[t].data()) = qx;
    VMap<NU>(Qu_[t].data()) = qu;
    VMap<NU>(k_[t].data()).noalias() = CMap<NU, NU>(Qinv_[t].data()).lazyProduct(qu);  // k = Quu^-1 Qu
    VMap<NX> Vx(Vx_[t].data());
    Vx = qx;
    Vx.noalias() -= CMapRow<NU, NX>(K_[t].data()).transpose().lazyProduct(qu);
  }
}

// SolverCSQP::forwardPass (into dx~, du~) and SolverCSQP::forwardPass_without_constraints (into dx, du)
template <int NX>
void FastCSQP::rollout(std::vector<Eigen::VectorXd>& dxs, std::vector<Eigen::VectorXd>& dus) {
  typedef Eigen::Matrix<double, NX, 1> VecX;
  typedef Eigen::Matrix<double, NU, 1> VecU;
  const std::size_t T = problem_->get_T();
  const auto& datas = problem_->get_runningDatas();
  for (std::size_t t = 0; t < T; ++t) {
    const auto& d = datas[t];
    const VecX dx = CVMap<NX>(dxs[t].data());
    VecU du = -CVMap<NU>(k_[t].data());
    du.noalias() -= CMapRow<NU, NX>(K_[t].data()).lazyProduct(dx);
    VMap<NU>(dus[t].data()) = du;
    VecX next = CVMap<NX>(fs_[t + 1].data());
    next.noalias() += CMap<NX, NX>(d->Fx.data()).lazyProduct(dx);
    next.noalias() += CMap<NX, NU>(d->Fu.data()).lazyProduct(du);
    VMap<NX>(dxs[t + 1].data()) = next;
  }
}

// SolverCSQP::update_lagrangian_parameters
template <int NX>
void FastCSQP::update_lagrangian(const int iter) {
  norm_primal_ = -std::numeric_limits<double>::infinity();
  norm_dual_ = -std::numeric_limits<double>::infinity();
  norm_primal_rel_ = -std::numeric_limits<double>::infinity();
  norm_dual_rel_ = -std::numeric_limits<double>::infinity();
  const std::size_t T = problem_->get_T();
  const auto& models = problem_->get_runningModels();
  const auto& datas = problem_->get_runningDatas();
  const bool norms = iter % static_cast<int>(rho_update_interval_) == 0;
  for (std::size_t t = 0; t <= T; ++t) {
    const bool term = t == T;
    const auto& m = term ? problem_->get_terminalModel() : models[t];
    const auto& d = term ? problem_->get_terminalData() : datas[t];
    const std::size_t ng = m->get_ng();
    if (ng == 0) {
      dx_[t] = dxtilde_[t];
      if (!term) du_[t] = dutilde_[t];
      continue;
    }
    z_prev_[t] = z_[t];
    // G dx~ + G du~ over the non-zero rows (the others are zero)
    Eigen::VectorXd& cdx = cdx_[t];
    cdx.setZero();
    const CVMap<NX> dx(dxtilde_[t].data());
    if (lead_[t] == NQ)
      for (int i : rows_x_[t]) cdx[i] = CVMap<NQ>(GxT_[t].col(i).data()).dot(dx.template head<NQ>());
    else
      for (int i : rows_x_[t]) cdx[i] = CVMap<NX>(GxT_[t].col(i).data()).dot(dx);
    if (!term) {
      const CVMap<NU> du(dutilde_[t].data());
      for (int i : rows_u_[t]) cdx[i] += CVMap<NU>(GuT_[t].col(i).data()).dot(du);
    }
    z_relaxed_[t].noalias() = alpha_ * cdx;
    z_relaxed_[t].noalias() += (1. - alpha_) * z_[t];
    Eigen::VectorXd& tmp = dual_[t];
    tmp = y_[t].cwiseProduct(inv_rho_vec_[t]);
    z_[t] = z_relaxed_[t] + tmp;
    z_[t] = z_[t].cwiseMax(m->get_g_lb() - d->g).cwiseMin(m->get_g_ub() - d->g);
    y_[t] += rho_vec_[t].cwiseProduct(z_relaxed_[t] - z_[t]);
    dx_[t] = dxtilde_[t];
    if (!term) du_[t] = dutilde_[t];
    if (norms) {
      tmp = rho_vec_[t].cwiseProduct(z_[t] - z_prev_[t]);
      if (update_rho_with_heuristic_) {
        norm_dual_ = std::max(norm_dual_, tmp.lpNorm<Eigen::Infinity>());
        norm_dual_rel_ = std::max(norm_dual_rel_, y_[t].lpNorm<Eigen::Infinity>());
      } else {
        norm_dual_ = std::max(norm_dual_, (d->Gx.transpose() * tmp).lpNorm<Eigen::Infinity>());
        if (!term) norm_dual_ = std::max(norm_dual_, (d->Gu.transpose() * tmp).lpNorm<Eigen::Infinity>());
        norm_dual_rel_ = std::max(norm_dual_rel_, (d->Gx.transpose() * y_[t]).lpNorm<Eigen::Infinity>());
        if (!term) norm_dual_rel_ = std::max(norm_dual_rel_, (d->Gu.transpose() * y_[t]).lpNorm<Eigen::Infinity>());
      }
      norm_primal_ = std::max(norm_primal_, (cdx - z_[t]).lpNorm<Eigen::Infinity>());
      norm_primal_rel_ = std::max(norm_primal_rel_, cdx.lpNorm<Eigen::Infinity>());
      norm_primal_rel_ = std::max(norm_primal_rel_, z_[t].lpNorm<Eigen::Infinity>());
    }
  }
}

template void FastCSQP::direction<14>();
template void FastCSQP::direction<15>();
template void FastCSQP::direction<17>();

void expose_fast_csqp() {
  namespace bp = boost::python;
  bp::class_<FastCSQP, bp::bases<mim_solvers::SolverCSQP>, std::shared_ptr<FastCSQP>, boost::noncopyable>(
      "FastCSQP",
      "mim_solvers.SolverCSQP with its QP's ADMM iterations in fixed-size kernels (state tangent 14, 15 or 17, "
      "7 controls; other sizes or QP callbacks run CSQP's own). Same iterates up to rounding.",
      bp::init<std::shared_ptr<crocoddyl::ShootingProblem>>(bp::args("self", "problem")))
      .add_property("used_fixed_size", &FastCSQP::used_fixed_size)
      .add_property("min_qp_iters", &FastCSQP::get_min_qp_iters, &FastCSQP::set_min_qp_iters,
                    "QP iterations the first SQP iteration of a solve runs whatever the time budget (0: the budget "
                    "alone, CSQP's rule)")
      .def("supports", &FastCSQP::supports, bp::args("ndx", "nu"))
      .staticmethod("supports");
}

}  // namespace deburr
