# The 57 tasks of the MBA simulation benchmark (the one task registry).
# Loaded by mbabench/tasks.py with yaml.safe_load; `mbabench tasks` prints the merged result.
# Suite defaults hold everything that is the same for every task of a suite (DP3's configs are
# identical across the 50 MetaWorld tasks apart from the name, docs/protocol.md#metaworld); a task row
# only carries what differs. `object` is the simulator body (MuJoCo) or link (SAPIEN) whose pose MBA
# predicts, read from the simulator at each observation (MetaWorld: `geom:<name>` / `joint:<name>` name
# the body owning that geom or joint, for unnamed bodies); `object_note` says why that body. Every MetaWorld body was
# checked to move when the scripted expert solves the task (reach/reach-wall: nothing moves).

suites:
  metaworld:
    expert: scripted
    num_demos: 10
    episode_length: 200          # env steps, DP3's MetaWorld wrapper
    action_repeat: 1
    action_dim: 4
    agent_pos_dim: 9
    camera: corner2              # position overridden to (0.6, 0.295, 0.8) as DP3 does
    image_size: 84               # RGB fed to DP (DP3 stored 128x128; see docs/deviations.md)
    depth_size: 128              # depth render that is back-projected into the point cloud
    num_points: 512              # one N for demos and eval (DP3: 1024 saved, 512 at eval)
    # World-frame crop (metres). DP3 crops x(-0.5,1) y(-1.5,-0.4) z(-0.795,100) in a hand-rotated
    # camera frame in which the table top lies at about -0.797: its bound removes the table plane
    # (only roughly, as its rotation is ~2 deg off) and the floor. We keep the same intent exactly
    # in the world frame: everything 2 mm above the table top (z = 0), inside a box around the
    # table and robot, which also drops the floor (z = -0.91) and the far plane.
    crop_min: [-1.0, -0.5, 0.002]
    crop_max: [1.0, 1.5, 1.5]
    success: any_step
  adroit:
    expert: vrl3
    # privileged-state experts when no VRL3 checkpoint exists (docs/deviations.md): door and hammer are
    # scripted controllers, pen is sampling-based MPC (mbabench/experts/adroit_scripted.py); their
    # eval-expert scores are in docs/suites-and-experts.md#adroit
    fallback_expert: adroit_scripted
    num_demos: 10
    action_repeat: 2
    agent_pos_dim: 24
    image_size: 84
    depth_size: 84
    num_points: 512
    success: end_of_episode
    success_dp3: mean_of_last_two  # DP3's Adroit runner averages the last 2 flags (0 / 0.5 / 1)
  dexart:
    expert: ppo
    fallback_expert: dexart_scripted  # where no PPO checkpoint exists (generate-demos --dexart-expert auto)
    num_demos: 100
    action_repeat: 1
    action_dim: 22
    agent_pos_dim: 32
    camera: instance_1
    image_size: 84
    depth_size: 84
    num_points: 1024
    eval_max_steps: 50           # DP3's MultiStepWrapper cap for DexArt evaluation
    point_cloud_norm: identity   # DP3's dexart_dataset.py: point_cloud and imagin_robot unnormalized (others: limits)
    imagined_points: true        # DP3 appends imagin_robot's 96 xyz points to the 1024-point cloud
    training:                    # per-task training options, over the profile's (DP3's task yamls)
      max_train_episodes: 90     # of the 98 demos left after the 2 held out (DP3 dexart_*.yaml)
    success: end_of_episode

tasks:
  # ---- Adroit (gymnasium-robotics v1; DP3 used mj_envs v0, see docs/deviations.md) ----
  # Adroit point clouds are in the MuJoCo world frame (DP3: a camera-derived frame, see suites/adroit.py);
  # z > 0.005 drops the table top and the floor, keeping the hand and the objects, as DP3's crops do.
  - {id: adroit/hammer, group: adroit, env_id: AdroitHandHammer-v1, episode_length: 100, action_dim: 26, camera: top,
     crop_min: [-10.0, -10.0, 0.005], crop_max: [10.0, 10.0, 100.0],
     object: Object, object_note: 'the hammer body (3 slide + 3 hinge joints); the nail is secondary'}
  - {id: adroit/door, group: adroit, env_id: AdroitHandDoor-v1, episode_length: 100, action_dim: 28, camera: top,
     crop_min: [-10.0, -10.0, 0.005], crop_max: [10.0, 10.0, 100.0],
     object: latch, object_note: 'the latch/handle body: captures both the latch turn and the door swing'}
  - {id: adroit/pen, group: adroit, env_id: AdroitHandPen-v1, episode_length: 50, action_dim: 24, camera: vil_camera,
     crop_min: [-10.0, -10.0, 0.005], crop_max: [10.0, 10.0, 100.0],
     object: Object, object_note: 'the pen body (free 6-DoF)'}
  # ---- DexArt (SAPIEN 3, procedurally built objects; see docs/deviations.md) ----
  - {id: dexart/laptop, group: dexart, env_id: dexart-laptop, episode_length: 250,
     crop_min: [0.1, -1.0, 0.0048], crop_max: [1.0, 2.0, 0.6],
     object: lid, object_note: 'the lid link, child of the revolute hinge'}
  - {id: dexart/faucet, group: dexart, env_id: dexart-faucet, episode_length: 250,
     crop_min: [0.1, -1.0, 0.0048], crop_max: [2.0, 1.0, 0.4],
     object: handle, object_note: 'the lever handle link, child of the revolute switch joint'}
  - {id: dexart/toilet, group: dexart, env_id: dexart-toilet, episode_length: 250,
     crop_min: [0.1, -2.0, -0.3], crop_max: [2.0, 2.0, 0.8],
     object: lid, object_note: 'the lid link, child of the revolute hinge'}
  - {id: dexart/bucket, group: dexart, env_id: dexart-bucket, episode_length: 100, agent_pos_dim: 33,
     crop_min: [0.1, -2.0, -0.29], crop_max: [2.0, 2.0, 0.4],
     object: body, object_note: 'the bucket body (free root): the task lifts it; the handle is a revolute child'}
  # ---- MetaWorld (metaworld 3.1.1, v3 tasks) ----
  - {id: metaworld/button-press, group: easy, env_id: button-press-v3, object: button, object_note: 'the button (slides when pressed)'}
  - {id: metaworld/button-press-topdown, group: easy, env_id: button-press-topdown-v3, object: button, object_note: 'the button (slides when pressed)'}
  - {id: metaworld/button-press-topdown-wall, group: easy, env_id: button-press-topdown-wall-v3, object: button, object_note: 'the button (slides when pressed)'}
  - {id: metaworld/button-press-wall, group: easy, env_id: button-press-wall-v3, object: button, object_note: 'the button (slides when pressed)'}
  - {id: metaworld/coffee-button, group: easy, env_id: coffee-button-v3, object: cmbutton, object_note: 'the coffee-machine button (slides when pressed)'}
  - {id: metaworld/dial-turn, group: easy, env_id: dial-turn-v3, object: 'joint:knob_Joint_1', object_note: 'the dial knob (its body is unnamed: the body of hinge knob_Joint_1; rotates in place, body `dial` is its static mount)'}
  - {id: metaworld/door-close, group: easy, env_id: door-close-v3, object: door_link, object_note: 'the door leaf (hinged)'}
  - {id: metaworld/door-lock, group: easy, env_id: door-lock-v3, object: lock_link, object_note: 'the lock lever'}
  - {id: metaworld/door-open, group: easy, env_id: door-open-v3, object: door_link, object_note: 'the door leaf (hinged)'}
  - {id: metaworld/door-unlock, group: easy, env_id: door-unlock-v3, object: lock_link, object_note: 'the lock lever'}
  - {id: metaworld/drawer-close, group: easy, env_id: drawer-close-v3, object: drawer_link, object_note: 'the drawer (slides)'}
  - {id: metaworld/drawer-open, group: easy, env_id: drawer-open-v3, object: drawer_link, object_note: 'the drawer (slides)'}
  - {id: metaworld/faucet-close, group: easy, env_id: faucet-close-v3, object: faucet_link2, object_note: 'the faucet handle (rotates); the raw obs uses the static base'}
  - {id: metaworld/faucet-open, group: easy, env_id: faucet-open-v3, object: faucet_link2, object_note: 'the faucet handle (rotates); the raw obs uses the static base'}
  - {id: metaworld/handle-press, group: easy, env_id: handle-press-v3, object: handle_link, object_note: 'the handle (slides down)'}
  - {id: metaworld/handle-press-side, group: easy, env_id: handle-press-side-v3, object: handle_link, object_note: 'the handle (slides down)'}
  - {id: metaworld/handle-pull, group: easy, env_id: handle-pull-v3, object: handle_link, object_note: 'the handle (slides up)'}
  - {id: metaworld/handle-pull-side, group: easy, env_id: handle-pull-side-v3, object: handle_link, object_note: 'the handle (slides up)'}
  - {id: metaworld/lever-pull, group: easy, env_id: lever-pull-v3, object: lever_link1, object_note: 'the lever arm (rotates)'}
  - {id: metaworld/peg-unplug-side, group: easy, env_id: peg-unplug-side-v3, object: plug1, object_note: 'the plug pulled out'}
  - {id: metaworld/plate-slide, group: easy, env_id: plate-slide-v3, object: 'geom:puck', object_note: 'the plate (its body is unnamed: the body owning geom puck; slides, never rotates)'}
  - {id: metaworld/plate-slide-back, group: easy, env_id: plate-slide-back-v3, object: 'geom:puck', object_note: 'the plate (its body is unnamed: the body owning geom puck; slides, never rotates)'}
  - {id: metaworld/plate-slide-back-side, group: easy, env_id: plate-slide-back-side-v3, object: 'geom:puck', object_note: 'the plate (its body is unnamed: the body owning geom puck; slides, never rotates)'}
  - {id: metaworld/plate-slide-side, group: easy, env_id: plate-slide-side-v3, object: 'geom:puck', object_note: 'the plate (its body is unnamed: the body owning geom puck; slides, never rotates)'}
  - {id: metaworld/reach, group: easy, env_id: reach-v3, object: obj, object_note: 'the puck; nothing moves in reach tasks (the goal is a site), so the MBA target is constant'}
  - {id: metaworld/reach-wall, group: easy, env_id: reach-wall-v3, object: obj, object_note: 'the puck; nothing moves in reach tasks (the goal is a site), so the MBA target is constant'}
  - {id: metaworld/window-close, group: easy, env_id: window-close-v3, object: windowb_a, object_note: 'the sliding window pane (body `window` is the static frame)'}
  - {id: metaworld/window-open, group: easy, env_id: window-open-v3, object: windowb_a, object_note: 'the sliding window pane (body `window` is the static frame)'}
  - {id: metaworld/basketball, group: medium, env_id: basketball-v3, object: bsktball, object_note: 'the ball'}
  - {id: metaworld/bin-picking, group: medium, env_id: bin-picking-v3, object: obj, object_note: 'the cube moved between bins'}
  - {id: metaworld/box-close, group: medium, env_id: box-close-v3, object: top_link, object_note: 'the lid placed on the box'}
  - {id: metaworld/coffee-pull, group: medium, env_id: coffee-pull-v3, object: obj, object_note: 'the mug'}
  - {id: metaworld/coffee-push, group: medium, env_id: coffee-push-v3, object: obj, object_note: 'the mug'}
  - {id: metaworld/hammer, group: medium, env_id: hammer-v3, object: hammer, object_note: 'the hammer (the nail is secondary)'}
  - {id: metaworld/peg-insert-side, group: medium, env_id: peg-insert-side-v3, object: peg, object_note: 'the peg inserted into the box'}
  - {id: metaworld/push-wall, group: medium, env_id: push-wall-v3, object: obj, object_note: 'the puck'}
  - {id: metaworld/soccer, group: medium, env_id: soccer-v3, object: soccer_ball, object_note: 'the ball'}
  - {id: metaworld/sweep, group: medium, env_id: sweep-v3, object: obj, object_note: 'the puck swept off the table'}
  - {id: metaworld/sweep-into, group: medium, env_id: sweep-into-v3, object: obj, object_note: 'the puck swept into the hole'}
  - {id: metaworld/assembly, group: hard, env_id: assembly-v3, object: RoundNut, object_note: 'the nut the gripper carries onto the peg'}
  - {id: metaworld/hand-insert, group: hard, env_id: hand-insert-v3, object: obj, object_note: 'the block pushed into the hole'}
  - {id: metaworld/pick-out-of-hole, group: hard, env_id: pick-out-of-hole-v3, object: obj, object_note: 'the peg lifted out of the hole'}
  - {id: metaworld/pick-place, group: hard, env_id: pick-place-v3, object: obj, object_note: 'the puck'}
  - {id: metaworld/push, group: hard, env_id: push-v3, object: obj, object_note: 'the puck'}
  - {id: metaworld/push-back, group: hard, env_id: push-back-v3, object: obj, object_note: 'the puck'}
  - {id: metaworld/disassemble, group: very_hard, env_id: disassemble-v3, object: RoundNut, object_note: 'the nut lifted off the peg'}
  - {id: metaworld/pick-place-wall, group: very_hard, env_id: pick-place-wall-v3, object: obj, object_note: 'the puck'}
  - {id: metaworld/shelf-place, group: very_hard, env_id: shelf-place-v3, object: obj, object_note: 'the block placed on the shelf'}
  - {id: metaworld/stick-pull, group: very_hard, env_id: stick-pull-v3, object: stick, object_note: 'the stick (the thermos it pulls is secondary)'}
  - {id: metaworld/stick-push, group: very_hard, env_id: stick-push-v3, object: stick, object_note: 'the stick (the thermos it pushes is secondary)'}
