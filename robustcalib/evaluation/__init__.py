"""robustcalib.evaluation"""
