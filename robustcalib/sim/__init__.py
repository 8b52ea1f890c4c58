"""robustcalib.sim"""
