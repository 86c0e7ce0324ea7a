extends: ippo
description: "S-IPPO for the combat task as in chapter 5 of the thesis Autonomous Drone Control: A Reinforcement Learning Approach (Hansen): the ippo preset trained in chunks of 1e7 steps; every side's policy joins its population at each chunk end, and at the end of a chunk, with probability p = 0.2, the defender plays the next chunk against an attacker drawn uniformly from the frozen attacker population instead of the live one (the live attacker is paused for that chunk: it neither acts nor learns)"
multiagent: {pool_prob: 0.2, pool_sides: defender}
