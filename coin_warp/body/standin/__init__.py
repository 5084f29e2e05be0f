"""The pieces the built-in stand-in body is generated from (see coin_warp.body.builtin).

shape: the body as a signed distance field of simple primitives along the rest skeleton;
surface: that field turned into a closed mesh of exactly SMPL's size;
rig: skinning weights and the joint regressor;
blendshapes: the shape directions and pose correctives.
"""
