"""The clip split and the joints the held-out evaluation scores (see bench/heldout/README.md)."""

# CMU clips of ../shared/data/cmu: the held-out ones give the reported numbers only; tuning and
# any training use the training clips (and the project's own motions).
HELDOUT = ("23_15", "09_01", "131_03", "115_06")
TRAINING = ("131_01", "75_17", "74_06")
# Training clips with fast, wide arm motion, which the three above lack: other subjects' trials
# (22: subject A beside 23_15's subject B; 16: not held out), kept in bench/heldout/cmu_extra.
# Not part of TRAINING: the wide scene set draws its second person from HELDOUT + TRAINING.
TRAINING_EXTRA = ("22_16", "16_37")

# The 21 body joints: the 31 cmu_mb joints without the fingers and thumbs (LeftFingerBase,
# LeftHandFinger1, LThumb and the right ones), the toes (LeftToeBase, RightToeBase) and the
# pelvis's hip-joint helpers (LHipJoint, RHipJoint, whose heads are the pelvis's own).
BODY21 = ("Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
          "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
          "RightShoulder", "RightArm", "RightForeArm", "RightHand",
          "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot")
