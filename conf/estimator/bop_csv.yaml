# Estimates from a BOP results CSV (scene_id,im_id,obj_id,score,R,t,time; t in mm),
# the format GDR-Net and other BOP methods write.
name: bop_csv
path: ???
min_score: null            # drop estimates scored lower; null = keep all
