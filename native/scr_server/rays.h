// Range finders over TORCS track geometry: the distance from the car to the
// edge of the main track surface along a ray, walking from segment to segment.
#ifndef RACER_SCR_RAYS_H
#define RACER_SCR_RAYS_H

#include <track.h>

namespace scr {

// Distance in metres from a point of segment `seg` to the first crossing of a
// track edge along a ray, or `range` when none lies within `range` metres.
//   to_left   m from the point to the segment's left edge (tTrkLocPos::toLeft)
//   to_start  position along the segment: m on straights, rad on turns
//             (tTrkLocPos::toStart)
//   phi       ray heading relative to the track's forward direction, rad,
//             positive towards the left
//
// Each segment is modelled as the standard server models it: of constant width
// seg->startWidth, its left edge continuous with the previous segment's, so a
// ray's distance from the left edge carries over from one segment to the next.
double ray_to_edge(const tTrackSeg* seg, double to_left, double to_start, double phi, double range);

}  // namespace scr

#endif
