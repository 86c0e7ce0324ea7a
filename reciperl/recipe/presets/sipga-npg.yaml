extends: sipga-iwpg
description: "NPG as in the sipga paper code: CG 10 iterations, damping 0.1, FVP on every 4th observation"
trust_region: {kind: natural, delta: 0.01, cg_iters: 10, cg_tol: 1.0e-10, damping: 0.1, fvp_subsample: 4}
update: {epochs: 1}
lr: {schedule: constant}
