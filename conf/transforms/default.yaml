# racer.transforms.TransformsConfig
stage: 1
steer_noise: 0.15
vecnorm: false
reward_scale: 1.0
reward_clip: null
aids: {}                   # overrides of racer.transforms.AidsConfig, added with +: +transforms.aids.upshift_rpm=8200
