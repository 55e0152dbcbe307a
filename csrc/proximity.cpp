// The distance pass of deburr.models.proximity.PairRanker.rank in one native call (the Python loop there stays the
// reference; tests/ocp/test_collision_slots.py holds the two equal): per configuration, a lower bound on every
// robot-scene pair's signed distance (PairRanker.lower_bounds: bounding spheres and the shapes' projections), then
// coal's exact distance for the pairs whose bound is below the activation distance. The grouping and the choice of
// the nearest pairs stay in Python (a handful of entries).
#include <cmath>
#include <limits>
#include <stdexcept>
#include <vector>

#include <boost/python.hpp>
#include <eigenpy/eigenpy.hpp>

#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/collision/distance.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/geometry.hpp>
#include <pinocchio/spatial.hpp>

namespace deburr {

typedef Eigen::VectorXd VectorXd;
typedef Eigen::MatrixXd MatrixXd;
typedef Eigen::Vector3d Vector3d;

// the scene side of a pair (deburr.models.proximity.BOUND_*): 0 = its bounding sphere alone
constexpr int BOUND_PLANE = 1, BOUND_BOX = 2, BOUND_CAPSULE = 3;

class PairDistancePass {
 public:
  // robot_geoms (R,): geometry index of each robot body; robot_radius (R,): its bounding radius; robot_seg (R, 2): its
  // segment's half-length along the local z and its radius; pair_robot (P,): the local robot index of pair k; kind
  // (P,): the scene side's shape (BOUND_*); centre (P, 3): the scene side's bounding-sphere centre or plane point;
  // normal (P, 3): a plane's normal; axes (P, 9): the scene side's rotation, row-major (a box's axes, a capsule's axis
  // in column 2); half (P, 3): a box's half sides, a capsule's (0, radius, half-length); scene_radius (P,)
  PairDistancePass(const pinocchio::Model& model, const pinocchio::GeometryModel& gm,
                   const Eigen::VectorXi& robot_geoms, const VectorXd& robot_radius, const MatrixXd& robot_seg,
                   const Eigen::VectorXi& pair_robot, const Eigen::VectorXi& kind, const MatrixXd& centre,
                   const MatrixXd& normal, const MatrixXd& axes, const MatrixXd& half, const VectorXd& scene_radius)
      : model_(model), gm_(gm), data_(model), gdata_(gm), robot_geoms_(robot_geoms), robot_radius_(robot_radius),
        robot_seg_(robot_seg), pair_robot_(pair_robot), kind_(kind), centre_(centre), normal_(normal), axes_(axes),
        half_(half), scene_radius_(scene_radius) {
    const long P = static_cast<long>(gm.collisionPairs.size());
    const long R = robot_geoms.size();
    if (robot_radius.size() != R || robot_seg.rows() != R || robot_seg.cols() != 2 || pair_robot.size() != P ||
        kind.size() != P || centre.rows() != P || centre.cols() != 3 || normal.rows() != P || normal.cols() != 3 ||
        axes.rows() != P || axes.cols() != 9 || half.rows() != P || half.cols() != 3 || scene_radius.size() != P)
      throw std::invalid_argument("PairDistancePass: one entry per robot body and one per collision pair");
    for (long k = 0; k < P; ++k) {
      if (pair_robot[k] < 0 || pair_robot[k] >= R)
        throw std::invalid_argument("PairDistancePass: robot index out of range");
      if (kind[k] < 0 || kind[k] > BOUND_CAPSULE) throw std::invalid_argument("PairDistancePass: unknown shape kind");
    }
    for (long i = 0; i < R; ++i)
      if (robot_geoms[i] < 0 || robot_geoms[i] >= static_cast<int>(gm.geometryObjects.size()))
        throw std::invalid_argument("PairDistancePass: geometry index out of range");
    for (std::size_t g = 0; g < gm.geometryObjects.size(); ++g)
      if (gm.geometryObjects[g].parentJoint == 0) gdata_.oMg[g] = gm.geometryObjects[g].placement;
  }

  // Lower bounds (P,) [m] at q: PairRanker.lower_bounds (the same formulas, in the same order).
  VectorXd lower_bounds(const VectorXd& q) {
    place(q);
    const long P = pair_robot_.size();
    VectorXd lb(P);
    for (long k = 0; k < P; ++k) {
      const long i = pair_robot_[k];
      const pinocchio::SE3& oMg = gdata_.oMg[robot_geoms_[i]];
      const Vector3d rc = oMg.translation();
      const Vector3d u = oMg.rotation().col(2);
      const double L = robot_seg_(i, 0), r = robot_seg_(i, 1);
      const Vector3d d = rc - centre_.row(k).transpose();
      double b = d.norm() - robot_radius_[i] - scene_radius_[k];
      if (kind_[k] == BOUND_PLANE) {
        const Vector3d nrm = normal_.row(k).transpose();
        b = d.dot(nrm) - L * std::abs(u.dot(nrm)) - r;
      } else if (kind_[k] == BOUND_BOX) {
        double gap = -std::numeric_limits<double>::infinity(), ext_u = 0.0;
        for (int j = 0; j < 3; ++j) {
          const Vector3d a(axes_(k, j), axes_(k, 3 + j), axes_(k, 6 + j));  // column j of the row-major rotation
          const double ua = std::abs(u.dot(a));
          gap = std::max(gap, std::abs(d.dot(a)) - L * ua - half_(k, j));
          ext_u += half_(k, j) * ua;
        }
        gap = std::max(gap, std::abs(d.dot(u)) - L - ext_u);
        b = std::max(b, gap - r);
      } else if (kind_[k] == BOUND_CAPSULE) {
        const Vector3d us(axes_(k, 2), axes_(k, 5), axes_(k, 8));
        const double Ls = half_(k, 2), rs = half_(k, 1);
        const double uu = std::abs(us.dot(u));
        const double g1 = std::abs(d.dot(us)) - Ls - L * uu;
        const double g2 = std::abs(d.dot(u)) - L - Ls * uu;
        b = std::max(b, std::max(g1, g2) - r - rs);
      }
      lb[k] = b;
    }
    return lb;
  }

  // The distances of PairRanker.rank over the configurations qs (rows): returns (best (P,), first (P,), exact) with
  // best[k] the ranking distance of pair k (inf: not near), first[k] its exact distance at qs[0] where computed (NaN
  // otherwise), exact the number of coal distances computed. A pair near at a configuration keeps that distance (it is
  // not computed again at the later ones). exempt (P,): pairs never ranked.
  boost::python::tuple rank(const MatrixXd& qs, const Eigen::VectorXi& exempt, double activation) {
    const long P = pair_robot_.size();
    if (exempt.size() != P) throw std::invalid_argument("rank: exempt needs one entry per collision pair");
    if (qs.cols() != model_.nq || qs.rows() < 1 || !qs.allFinite())
      throw std::invalid_argument("rank: qs must be finite configurations, one per row");
    const double inf = std::numeric_limits<double>::infinity();
    VectorXd best = VectorXd::Constant(P, inf);
    VectorXd first = VectorXd::Constant(P, std::numeric_limits<double>::quiet_NaN());
    long exact = 0;
    for (long c = 0; c < qs.rows(); ++c) {
      const VectorXd lb = lower_bounds(qs.row(c).transpose());
      for (long k = 0; k < P; ++k) {
        if (!(lb[k] < activation) || exempt[k]) continue;
        if (c > 0 && best[k] < inf) continue;  // near at an earlier configuration: that distance stands
        const double d = pinocchio::computeDistance(gm_, gdata_, static_cast<std::size_t>(k)).min_distance;
        ++exact;
        if (c == 0) first[k] = d;
        if (d < activation && d < best[k]) best[k] = d;
      }
    }
    return boost::python::make_tuple(best, first, exact);
  }

 private:
  void place(const VectorXd& q) {
    if (q.size() != model_.nq) throw std::invalid_argument("PairDistancePass: q has the wrong size");
    pinocchio::forwardKinematics(model_, data_, q);
    for (long i = 0; i < robot_geoms_.size(); ++i) {
      const pinocchio::GeometryObject& go = gm_.geometryObjects[robot_geoms_[i]];
      gdata_.oMg[robot_geoms_[i]] = data_.oMi[go.parentJoint] * go.placement;
    }
  }

  pinocchio::Model model_;
  pinocchio::GeometryModel gm_;
  pinocchio::Data data_;
  pinocchio::GeometryData gdata_;
  Eigen::VectorXi robot_geoms_;
  VectorXd robot_radius_;
  MatrixXd robot_seg_;
  Eigen::VectorXi pair_robot_, kind_;
  MatrixXd centre_, normal_, axes_, half_;
  VectorXd scene_radius_;
};

namespace bp = boost::python;

void expose_proximity() {
  bp::class_<PairDistancePass, boost::noncopyable>(
      "PairDistancePass",
      "The distance pass of deburr.models.proximity.PairRanker.rank (lower bounds, then coal for the near pairs).",
      bp::init<const pinocchio::Model&, const pinocchio::GeometryModel&, const Eigen::VectorXi&, const VectorXd&,
               const MatrixXd&, const Eigen::VectorXi&, const Eigen::VectorXi&, const MatrixXd&, const MatrixXd&,
               const MatrixXd&, const MatrixXd&, const VectorXd&>(
          bp::args("self", "model", "geom_model", "robot_geoms", "robot_radius", "robot_seg", "pair_robot", "kind",
                   "centre", "normal", "axes", "half", "scene_radius")))
      .def("lower_bounds", &PairDistancePass::lower_bounds, bp::args("self", "q"))
      .def("rank", &PairDistancePass::rank, bp::args("self", "qs", "exempt", "activation"));
}

}  // namespace deburr
