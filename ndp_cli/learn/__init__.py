"""Learning the downwash force: the spectrally normalized MLP, its training, the γ sweep and the bundle.

Features are ``neighbour - ego`` relative position (m) and velocity (m/s) in
world ENU; targets are the disturbance force on the ego vehicle (N), world ENU.
The exported network maps these raw units directly (an input scaling it trained with is folded into its first layer).
"""
