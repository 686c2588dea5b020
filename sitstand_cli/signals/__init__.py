"""Signal processing on recordings: filters, seat-off and phase events, sagittal kinematics from
markers, landmarks and the anatomical zero.
"""
