defaults:
  - network: mlp            # agent/network=mlp|dueling, or any torch module's _target_ (engine=torch)
  - _self_

batch_size: 10              # minibatch per environment step, paper: 10, 50, 100, 150
fit_batch_size: 32          # Keras' model.fit default: a minibatch is ceil(batch_size / 32) Adam steps;
                            # null: one Adam step on the whole minibatch
fit_targets: minibatch      # targets predicted once, before the minibatch's first Adam step (predict, then fit);
                            # chunk: again before each chunk's step (with fit_batch_size=1: Keras scripts that
                            # call fit once per sample in the minibatch loop)
lr: 0.001                   # Adam, Keras' default
adam_betas: [0.9, 0.999]    # Keras' defaults
adam_eps: 1.0e-7            # Keras' default (torch's is 1e-8)
gamma: 0.99                 # discount
target_sync_episodes: 10    # hard copy of the online weights every 10th episode
double: true                # true: the Double DQN target (eq. 3); false: DQN's max_a Q_target(s', a)
loss: mse                   # Keras' MSE, the paper's; or huber (delta 1)
