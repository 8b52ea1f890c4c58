"""robustcalib.engine"""
