// Rendered frames for racer's camera observations, written into a shared
// frame file before each tick's sensor message goes out.
//
// RACER_SCR_FRAMES names the frame file; unset, nothing here runs and the
// robot is the console robot it always was. racer's Python side
// (racer.envs.torcs.camera) creates the file and writes its header; the robot
// maps it, renders the scene of each tick itself (the graphic engine's
// refresh, into the back buffer) and reads the pixels back. The file:
//
//   header (64 bytes): "RACERCAM", uint32 version (1), width, height,
//                      depth (0/1), slots, settle (renders before a race's
//                      first frame, for a view that follows the car smoothly)
//   slots x slot: slot header (64 bytes: uint64 begin, end = the tick's
//                 sequence number, double time = the race clock, s),
//                 RGB uint8 [height][width][3] (bottom row first, as GL reads),
//                 then, with depth, at the next multiple of 64 bytes, float32
//                 [height][width] window depth (0 near .. 1 far); each slot
//                 padded to a multiple of 64 bytes
//
// Tick k (1 = the race's first) goes to slot k % slots: begin = k, the
// pixels, end = k, so a reader that sees begin == end == k read a whole frame
// of tick k. The frame shows the state the tick's sensor message reports.
//
// While frames are on, the scene is rendered only here, once a tick: the race
// engine's own display updates call a stand-in that renders nothing (so a
// view's smoothing sees the same updates in every run of a race, and frames
// repeat to the bit), and the race runs unpaced: the stand-in sets the
// engine's time multiplier so that its wall-clock pacing never waits.
// Physics steps as in the console race.
#ifndef RACER_SCR_CAMERA_H
#define RACER_SCR_CAMERA_H

struct Situation;

namespace scr {

// Map RACER_SCR_FRAMES at a race's start (TORCS loads the robot afresh for
// every race; no-op when unset or mapped). Exits with a message in the log
// when the file or the window is unusable.
void camera_open();

// True when frames are on.
bool camera_on();

// At each race's start, after camera_open: put the stand-in in place.
void camera_new_race();

// At each race's end: give the engine its own refresh back (TORCS unloads the
// robot between races, the stand-in with it) and unmap the file.
void camera_end_race();

// Render the scene of `s` and write it as tick `seq`'s frame.
void camera_capture(struct Situation* s, unsigned long long seq);

}  // namespace scr

#endif
