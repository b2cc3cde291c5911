"""The data layer: table schemas, raw readers, GNSS geometry and corrections, least squares,
labelling, feature assembly, sequence windows and the synthetic urban generator.

Pure functions over tables; imports nothing else of ours.
"""
