# python -m racer.explain policy=checkpoint|run [checkpoint=PATH] [run=DIR] [method=integrated_gradients|saliency]
#                         [component=0] [frame=M] [key=value ...]
# Attributions of a trained policy over one recorded standing-start attempt (synchronous). The schema is
# racer.explain.__main__.ExplainConfig: racer.evaluate's policy, race, env and transforms settings, and the
# method, the action component, the frame of the bar plot and the attempt's tick limit.
defaults:
  - explain_schema
  - _self_

hydra:
  run:
    dir: outputs/explain/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
