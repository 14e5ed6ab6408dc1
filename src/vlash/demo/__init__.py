"""`vlash demo`: the four inference modes side by side, no hardware, no download.

vlash demo [--key=value ...]            the shipped flow checkpoints on a dynamic task
                                        (`vlash.demo.flow`)
vlash demo scripted [--key=value ...]   a scripted chunk policy on a 2-joint reacher
                                        (`vlash.demo.scripted`)
"""
