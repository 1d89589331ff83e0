# @package env
# train=demo (the README main job) learns on a smaller crowd so that it navigates in minutes
num_humans: 6
