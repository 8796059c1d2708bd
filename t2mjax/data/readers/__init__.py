"""Readers: one module per input format, each turning a source into a RawClip or raising ClipSkipped.

discover.find_sources walks the build's SRC paths and says which reader owns each file or folder.
"""
