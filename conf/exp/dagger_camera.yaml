# @package _global_
# A camera student of the planner (issue 38; seed 001's multimodal CILRS inputs): DAgger distils the planner into
# racer.models.CameraStudent, which reads the rendered frame (seed 003's CNN) fused with the SCR vector.
#   python -m racer.train +exp=dagger_camera race.track=corkscrew seed=0
#   python -m racer.train +exp=dagger_camera model.camera_vector=speed         # the frame and the measured speed
#   python -m racer.train +exp=dagger_camera env.camera.depth=true             # RGBD, seed 001's early fusion
#   python -m racer.evaluate policy=checkpoint checkpoint=<run>/student.pt     # renders the frames it learnt from
#   python -m racer.explain policy=checkpoint checkpoint=<run>/student.pt      # Grad-CAM on its frames
# Each TORCS instance renders under its own Xvfb (racer.envs.torcs.camera): about 0.05 of a console race's speed.
defaults:
  - override /loss: dagger
  - override /model: camera  # the frame fused with the whole SCR vector: on corkscrew (seed 0) this student
                             # lapped; the frame with the speed alone and the vector alone (model=mlp
                             # env.camera=null) did not
expert: planner
env:
  camera:
    width: 50
    height: 50
    view: chase_high         # 20 m behind the car: the road ahead and the car's place on it
loss:
  demo_steps: 40000          # the main job's base budget (base_build): 40k demonstrations, 2 x 10k learner steps
  iterations: 2
  steps_per_iter: 10000
  expert_noise: 0.05         # DART, as the main job's base: N(0, 0.05) on the planner's executed steer, each draw
  expert_noise_ticks: 10     # held 10 ticks, so the demonstrations show how it recovers
  mirror: true               # each frame also flipped left to right with its steer negated: a student of the
                             # frames alone learnt the places by their scenery (its steer on a flipped frame
                             # uncorrelated with its steer on the frame), not the road's shape
  epochs: 10
  patience: 3
  batch_size: 256
transforms:
  lap_clock: false           # a mirror image keeps its place on the lap (loss.mirror)
threads: 2                   # the CNN's fits; TORCS waits while they run
