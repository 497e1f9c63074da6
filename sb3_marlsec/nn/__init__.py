"""Networks: every agent's MLP batched into one grouped matmul per layer (:mod:`.batched`), the agents'
observation and action layout and the softmaxes over it (:mod:`.layout`), and QMIX's recurrent agent
(:mod:`.rnn`)."""
