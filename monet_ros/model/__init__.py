"""The MoNet network family (MoNet, ViTNet, MUL, Iden, NoLGC), its config and losses."""
