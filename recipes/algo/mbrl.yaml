# The paper's iterative model-based RL: world model + pMPC, refit after every trial (loop.*).
name: mbrl
