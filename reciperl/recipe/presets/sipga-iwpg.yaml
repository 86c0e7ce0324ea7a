extends: sipga-ppo
description: "IWPG as in the sipga paper code: M full-batch importance-weighted steps, separate value net"
objective: {kind: iwpg}
