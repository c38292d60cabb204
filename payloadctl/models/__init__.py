"""Black-box models of the thesis: DMDc (eqs. 4.4-4.10) and HAVOK (eqs. 4.11-4.18) with delay
coordinates, their rollouts and NMAE score (sec. 4.6.2), under the honest or thesis protocol.

    from payloadctl.models.fitting import identify         # a fitted linear.LinearModel
    from payloadctl.models.prediction import score         # its rollouts and NMAE on a flight
"""
