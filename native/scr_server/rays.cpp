// The walk works in each segment's own plane frame, +X forward at the
// segment's start and +Y to the left:
//   straight: origin at the start of the left edge; the segment is the
//             rectangle 0 <= X <= length, -width <= Y <= 0.
//   left turn: origin at the turn's centre; the segment is the annulus sector
//             radiusl <= r <= radiusr, 0 <= theta <= arc (counter-clockwise
//             from the start radial line, which lies along +X).
//   right turn: the mirror image of a left turn, measured from the inner
//             (right) edge; the walk mirrors on entry and back on exit.
// A ray inside a segment leaves it through one of four borders: two edges
// (the walk ends) or the start or end line (it continues in the neighbour with
// the same distance from the left edge and the same heading relative to the
// track direction).
#include "rays.h"

#include <cmath>
#include <initializer_list>
#include <limits>

namespace scr {
namespace {

constexpr double kEps = 1e-9;
constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr int kMaxSegments = 4000;  // bound on the walk, far above any track

struct Vec {
    double x, y;
};

Vec operator+(Vec a, Vec b) { return {a.x + b.x, a.y + b.y}; }
Vec operator*(double k, Vec a) { return {k * a.x, k * a.y}; }
double dot(Vec a, Vec b) { return a.x * b.x + a.y * b.y; }
double cross(Vec a, Vec b) { return a.x * b.y - a.y * b.x; }
double norm(Vec a) { return std::sqrt(dot(a, a)); }

// Where the ray leaves a segment: how far it went, and the state it carries
// into the neighbour (to_left, heading relative to the track) when it leaves
// through the start or end line.
struct Exit {
    enum Kind { kEdge, kEnd, kStart } kind;
    double t;
    double to_left;
    double phi;
};

// Smallest t > 0 where p + t*d crosses the segment a + s*(b-a), s in [0, 1].
double hit_segment(Vec p, Vec d, Vec a, Vec b) {
    Vec e{b.x - a.x, b.y - a.y}, w{a.x - p.x, a.y - p.y};
    double den = cross(d, e);
    if (std::fabs(den) < 1e-15) return kInf;
    double t = cross(w, e) / den, s = cross(w, d) / den;
    return (t > kEps && s >= -1e-9 && s <= 1.0 + 1e-9) ? t : kInf;
}

// Smallest t > 0 where p + t*d (|d| = 1) meets the circle of radius r around
// the origin at a polar angle within [0, arc].
double hit_arc(Vec p, Vec d, double r, double arc) {
    double b = dot(p, d), c = dot(p, p) - r * r, disc = b * b - c;
    if (disc < 0) return kInf;
    double sq = std::sqrt(disc);
    for (double t : {-b - sq, -b + sq}) {
        if (t <= kEps) continue;
        Vec h = p + t * d;
        double theta = std::atan2(h.y, h.x);
        if (theta < -1e-9) theta += 2 * M_PI;
        if (theta <= arc + 1e-9) return t;
    }
    return kInf;
}

Exit walk_straight(const tTrackSeg* seg, double to_left, double to_start, double phi) {
    double len = seg->length, w = seg->startWidth;
    Vec p{to_start, -to_left}, d{std::cos(phi), std::sin(phi)};
    double t_edge = std::fmin(hit_segment(p, d, {0, 0}, {len, 0}), hit_segment(p, d, {0, -w}, {len, -w}));
    double t_end = hit_segment(p, d, {len, 0}, {len, -w});
    double t_start = hit_segment(p, d, {0, 0}, {0, -w});
    if (t_edge <= t_end && t_edge <= t_start) return {Exit::kEdge, t_edge, 0, 0};
    bool forward = t_end <= t_start;
    double t = forward ? t_end : t_start;
    return {forward ? Exit::kEnd : Exit::kStart, t, -(p + t * d).y, phi};
}

// A turn seen from its inner edge: `inner` and `outer` radii, `from_inner` m
// from the inner edge, `theta` rad from the start line, heading `phi` relative
// to the track direction, positive towards the inside.
Exit walk_turn(double inner, double outer, double arc, double from_inner, double theta, double phi) {
    double r0 = inner + from_inner;
    Vec p{r0 * std::cos(theta), r0 * std::sin(theta)};
    Vec fwd{-std::sin(theta), std::cos(theta)}, in{-std::cos(theta), -std::sin(theta)};
    Vec d = std::cos(phi) * fwd + std::sin(phi) * in;
    double t_edge = std::fmin(hit_arc(p, d, inner, arc), hit_arc(p, d, outer, arc));
    Vec end_dir{std::cos(arc), std::sin(arc)};
    double t_end = hit_segment(p, d, inner * end_dir, outer * end_dir);
    double t_start = hit_segment(p, d, {inner, 0}, {outer, 0});
    if (t_edge <= t_end && t_edge <= t_start) return {Exit::kEdge, t_edge, 0, 0};
    bool forward = t_end <= t_start;
    double t = forward ? t_end : t_start;
    double at = forward ? arc : 0.0;
    Vec fwd_b{-std::sin(at), std::cos(at)}, in_b{-std::cos(at), -std::sin(at)};
    return {forward ? Exit::kEnd : Exit::kStart, t, norm(p + t * d) - inner,
            std::atan2(dot(d, in_b), dot(d, fwd_b))};
}

Exit walk(const tTrackSeg* seg, double to_left, double to_start, double phi) {
    switch (seg->type) {
        case TR_LFT:
            return walk_turn(seg->radiusl, seg->radiusr, seg->arc, to_left, to_start, phi);
        case TR_RGT: {
            double w = seg->startWidth;
            Exit e = walk_turn(seg->radiusr, seg->radiusl, seg->arc, w - to_left, to_start, -phi);
            return {e.kind, e.t, w - e.to_left, -e.phi};
        }
        default:
            return walk_straight(seg, to_left, to_start, phi);
    }
}

// Position along a segment's far end, in its own unit (m or rad).
double along_end(const tTrackSeg* seg) { return seg->type == TR_STR ? seg->length : seg->arc; }

}  // namespace

double ray_to_edge(const tTrackSeg* seg, double to_left, double to_start, double phi, double range) {
    double travelled = 0.0;
    for (int n = 0; n < kMaxSegments && seg != nullptr; ++n) {
        Exit e = walk(seg, to_left, to_start, phi);
        if (!std::isfinite(e.t)) return range;
        travelled += e.t;
        if (e.kind == Exit::kEdge || travelled >= range) return std::fmin(travelled, range);
        to_left = e.to_left;
        phi = e.phi;
        seg = (e.kind == Exit::kEnd) ? seg->next : seg->prev;
        to_start = (e.kind == Exit::kEnd) ? 0.0 : along_end(seg);
    }
    return range;
}

}  // namespace scr
