// The distance pass of deburr.models.proximity.PairRanker.rank in one native call (the Python loop there stays the
// reference; tests/ocp/test_collision_slots.py holds the two equal): per configuration, a lower bound on every
// robot-scene pair's signed distance (bounding spheres, or the signed distance along a half-space's normal), then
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

class PairDistancePass {
 public:
  // robot_geoms (R,): geometry index of each robot body; robot_radius (R,): its bounding radius; pair_robot (P,): the
  // local robot index of pair k; is_plane (P,): the scene side is a half-space; centre (P, 3): the scene side's
  // bounding-sphere centre or plane point; normal (P, 3): a plane's normal; scene_radius (P,)
  PairDistancePass(const pinocchio::Model& model, const pinocchio::GeometryModel& gm,
                   const Eigen::VectorXi& robot_geoms, const VectorXd& robot_radius, const Eigen::VectorXi& pair_robot,
                   const Eigen::VectorXi& is_plane, const MatrixXd& centre, const MatrixXd& normal,
                   const VectorXd& scene_radius)
      : model_(model), gm_(gm), data_(model), gdata_(gm), robot_geoms_(robot_geoms), robot_radius_(robot_radius),
        pair_robot_(pair_robot), is_plane_(is_plane), centre_(centre), normal_(normal), scene_radius_(scene_radius) {
    const long P = static_cast<long>(gm.collisionPairs.size());
    const long R = robot_geoms.size();
    if (robot_radius.size() != R || pair_robot.size() != P || is_plane.size() != P || centre.rows() != P ||
        centre.cols() != 3 || normal.rows() != P || normal.cols() != 3 || scene_radius.size() != P)
      throw std::invalid_argument("PairDistancePass: one entry per robot body and one per collision pair");
    for (long k = 0; k < P; ++k)
      if (pair_robot[k] < 0 || pair_robot[k] >= R)
        throw std::invalid_argument("PairDistancePass: robot index out of range");
    for (long i = 0; i < R; ++i)
      if (robot_geoms[i] < 0 || robot_geoms[i] >= static_cast<int>(gm.geometryObjects.size()))
        throw std::invalid_argument("PairDistancePass: geometry index out of range");
    for (std::size_t g = 0; g < gm.geometryObjects.size(); ++g)
      if (gm.geometryObjects[g].parentJoint == 0) gdata_.oMg[g] = gm.geometryObjects[g].placement;
  }

  // Lower bounds (P,) [m] at q.
  VectorXd lower_bounds(const VectorXd& q) {
    place(q);
    const long P = pair_robot_.size();
    VectorXd lb(P);
    for (long k = 0; k < P; ++k) {
      const long i = pair_robot_[k];
      const Vector3d rc = gdata_.oMg[robot_geoms_[i]].translation();
      if (is_plane_[k])
        lb[k] = (rc - centre_.row(k).transpose()).dot(normal_.row(k).transpose()) - robot_radius_[i];
      else
        lb[k] = (rc - centre_.row(k).transpose()).norm() - robot_radius_[i] - scene_radius_[k];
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
  Eigen::VectorXi pair_robot_, is_plane_;
  MatrixXd centre_, normal_;
  VectorXd scene_radius_;
};

namespace bp = boost::python;

void expose_proximity() {
  bp::class_<PairDistancePass, boost::noncopyable>(
      "PairDistancePass",
      "The distance pass of deburr.models.proximity.PairRanker.rank (lower bounds, then coal for the near pairs).",
      bp::init<const pinocchio::Model&, const pinocchio::GeometryModel&, const Eigen::VectorXi&, const VectorXd&,
               const Eigen::VectorXi&, const Eigen::VectorXi&, const MatrixXd&, const MatrixXd&, const VectorXd&>(
          bp::args("self", "model", "geom_model", "robot_geoms", "robot_radius", "pair_robot", "is_plane", "centre",
                   "normal", "scene_radius")))
      .def("lower_bounds", &PairDistancePass::lower_bounds, bp::args("self", "q"))
      .def("rank", &PairDistancePass::rank, bp::args("self", "qs", "exempt", "activation"));
}

}  // namespace deburr
