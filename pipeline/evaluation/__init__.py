"""Objective gesture metrics by the protocols of their reference code: GENEA (genea.py), its variant by
QPGesture's authors (reprgesture.py), BEAT (beat.py), and the Fréchet gesture distance (fgd.py); protocol.py
names them, and positions.py gives every metric the same forward-kinematics positions."""
