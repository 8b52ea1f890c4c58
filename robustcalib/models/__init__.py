"""robustcalib.models"""
