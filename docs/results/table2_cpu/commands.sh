anyview generate --task classify_fruits --episodes 300 --seed 0 --image-size 64 --view-space default --out outputs/table2_cpu/datasets/classify_fruits-2e2fb56869.zarr --workers 1
anyview generate --task pull_drawer --episodes 300 --seed 0 --image-size 64 --view-space default --out outputs/table2_cpu/datasets/pull_drawer-d04ed08683.zarr --workers 1
anyview train --policy pm_dp --dataset outputs/table2_cpu/datasets/pull_drawer-d04ed08683.zarr --out outputs/table2_cpu/runs/pm_dp-pull_drawer-7efc1c2872 --preset cpu max_steps=6400 threads=1
anyview train --policy pm_dp --dataset outputs/table2_cpu/datasets/classify_fruits-2e2fb56869.zarr --out outputs/table2_cpu/runs/pm_dp-classify_fruits-6b6ae8c282 --preset cpu max_steps=6400 threads=1
anyview eval --checkpoint outputs/table2_cpu/runs/pm_dp-pull_drawer-7efc1c2872 --task pull_drawer --episodes 50 --seed 100000 --protocol free-view --calib-noise 0.0 --out outputs/table2_cpu/evals/pm_dp-pull_drawer-fe792ce4b9 --workers 1 --videos 2
anyview generate --task arrange_bottle --episodes 300 --seed 0 --image-size 64 --view-space default --out outputs/table2_cpu/datasets/arrange_bottle-0da60c87b6.zarr --workers 1
anyview train --policy pm_dp --dataset outputs/table2_cpu/datasets/arrange_bottle-0da60c87b6.zarr --out outputs/table2_cpu/runs/pm_dp-arrange_bottle-2a6b17c624 --preset cpu max_steps=6400 threads=1
anyview eval --checkpoint outputs/table2_cpu/runs/pm_dp-classify_fruits-6b6ae8c282 --task classify_fruits --episodes 50 --seed 100000 --protocol free-view --calib-noise 0.0 --out outputs/table2_cpu/evals/pm_dp-classify_fruits-98d7b494cb --workers 1 --videos 2
anyview generate --task push_stick --episodes 300 --seed 0 --image-size 64 --view-space default --out outputs/table2_cpu/datasets/push_stick-25f465c4d4.zarr --workers 1
anyview generate --task plan_path --episodes 300 --seed 0 --image-size 64 --view-space default --out outputs/table2_cpu/datasets/plan_path-7704b815a3.zarr --workers 1
anyview train --policy pm_dp --dataset outputs/table2_cpu/datasets/plan_path-7704b815a3.zarr --out outputs/table2_cpu/runs/pm_dp-plan_path-932b64d286 --preset cpu max_steps=6400 threads=1
anyview eval --checkpoint outputs/table2_cpu/runs/pm_dp-arrange_bottle-2a6b17c624 --task arrange_bottle --episodes 50 --seed 100000 --protocol free-view --calib-noise 0.0 --out outputs/table2_cpu/evals/pm_dp-arrange_bottle-0e1cb978e1 --workers 1 --videos 2
anyview generate --task strike_ball --episodes 300 --seed 0 --image-size 64 --view-space default --out outputs/table2_cpu/datasets/strike_ball-37b2862b0a.zarr --workers 1
