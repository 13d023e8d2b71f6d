#!/usr/bin/env python3
"""The upper level's choice of grasp type, split by the two terms of its score (Eq. 18:
score = E[CGP-UCB] + γ·d_ICP), from the grasp columns of episodes.csv (shared/record,
`score, gp_term, icp_term, icp_option, icp_margin, icp_term_correct`).

    scripts/grasp_split.py SWEEP_DIR/CONFIG [SWEEP_DIR/CONFIG2 ...]

Each argument holds one run per seed (SEED/episodes.csv, as `supervisor sweep` writes them).
Per 50-rollout block of learning rollouts, mean over the seeds (± std where given):
- correct: the chosen type is the object's own;
- prior right: the ICP prior's own pick (the type of the highest d_ICP) is the object's type;
- outvoted: the prior was right but the GP term chose another type (per 50 rollouts), and
  how many of those lifted the object; wrong prior: the prior itself was wrong (per 50);
- margin: mean γ·(max d_ICP − d_ICP chosen) of the outvoted choices (what the GP term made up);
- gp: mean and std over the block's choices of the chosen GP term; σ part = gp_term − µ;
