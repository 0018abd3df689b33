"""placeholder until the constants module lands"""
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)
