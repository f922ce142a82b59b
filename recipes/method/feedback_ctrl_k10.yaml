# Feedback-Ctrl at gain K = 10 N per unit relative mass deviation (paper Fig. 4: five gains).
name: feedback_ctrl
label: feedback_ctrl_k10
base_force: 4.0
gain: 10.0
