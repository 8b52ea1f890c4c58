"""robustcalib.losses"""
