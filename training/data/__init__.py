"""Data: the session format, BVH import, the bandai-walk split, training windows and augmentation."""
