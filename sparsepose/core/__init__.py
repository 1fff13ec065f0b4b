"""What every part of sparsepose shares: errors, the body model, quaternions and kinematics, the
integer scheme, file I/O, the movement-database (``.spd``) and model (``.spz``) formats and the
models' float inference (MLP forward pass, NNS search).

The trainer fits models, codegen turns them into C, the host talks to devices; all three import from
here, and nothing here imports from them. Nothing here imports torch.
"""
