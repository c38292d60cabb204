"""Black-box models of the thesis: DMDc (eqs. 4.4-4.10) and HAVOK (eqs. 4.11-4.18) with delay
coordinates, their rollouts and NMAE score (sec. 4.6.2), under the honest or thesis protocol.

    from payloadctl.models.dmdc import fit_dmdc
    from payloadctl.models.havok import fit_havok
    from payloadctl.models.identified import identify, score   # an identified linear.LinearModel
"""
