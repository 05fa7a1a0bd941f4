hidden: [256, 256, 128]    # actor and critics, LayerNorm after every hidden layer (Table 4)
